"""Open3D, imported without loading its Plotly viewer on the way.

``import open3d`` imports ``open3d.visualization.draw_plotly``, which imports Plotly and Dash (a
web-app framework): about half of Open3D's import time, for a viewer that no trial, detector or
dataset step uses. :func:`load_open3d` puts a stand-in for that one module in ``sys.modules``
before Open3D is first imported; its three functions (``get_plotly_fig``, ``draw_plotly``,
``draw_plotly_server``) import the real module when first called, so ``open3d.visualization``
works as documented. Where Open3D is imported already, it is returned as it is.
"""

from __future__ import annotations

import importlib.util
import sys
import types

_PLOTLY_MODULE = "open3d.visualization.draw_plotly"
_PLOTLY_FUNCTIONS = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


def _real_plotly_module():
    """The real ``draw_plotly`` module (imported on first use, under its own name)."""
    stand_in = sys.modules.get(_PLOTLY_MODULE)
    real = getattr(stand_in, "_real", None)
    if real is not None:
        return real
    import open3d

    path = open3d.__path__[0] + "/visualization/draw_plotly.py"
    spec = importlib.util.spec_from_file_location(_PLOTLY_MODULE, path)
    real = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(real)
    if stand_in is not None:
        stand_in._real = real
    return real


def _forwarder(name: str):
    def call(*args, **kwargs):
        return getattr(_real_plotly_module(), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"open3d.visualization.{name} (its module is imported on the first call)"
    return call


def load_open3d():
    """The ``open3d`` module, imported (once) without Plotly and Dash; see the module docstring."""
    if "open3d" in sys.modules:
        return sys.modules["open3d"]
    if _PLOTLY_MODULE not in sys.modules:
        stand_in = types.ModuleType(_PLOTLY_MODULE, "Open3D's Plotly viewer, imported on first use (sbgrasp)")
        stand_in._real = None
        for name in _PLOTLY_FUNCTIONS:
            setattr(stand_in, name, _forwarder(name))
        sys.modules[_PLOTLY_MODULE] = stand_in
    import open3d

    return open3d

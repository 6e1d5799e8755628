"""sbgrasp: scale-balanced 6-DoF grasp detection and a simulated Diana-7 grasp-trial harness.

Importing the package registers the gymnasium environments (``sbgrasp/IsolatedGrasp-v0`` and
``sbgrasp/ClutterGrasp-v0``) with gymnasium: at once when gymnasium is already imported, else the
moment it is (so ``import sbgrasp.trials`` and the other layers that need no environment do not
import gymnasium). Nothing heavy (pybullet, torch, open3d) is imported here.
"""

import sys as _sys

from sbgrasp._version import __version__  # noqa: F401


def _register_envs() -> None:
    from sbgrasp.envs.registration import register_envs

    register_envs()


def _register_when_gymnasium_loads() -> None:
    """Register the envs now if gymnasium is loaded, else right after its import finishes."""
    if "gymnasium" in _sys.modules:
        _register_envs()
        return
    import importlib.abc
    import importlib.util

    class _AfterGymnasium(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name != "gymnasium":
                return None
            if self in _sys.meta_path:
                _sys.meta_path.remove(self)
            spec = importlib.util.find_spec(name)
            if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
                return spec
            exec_module = spec.loader.exec_module

            def exec_and_register(module):
                exec_module(module)
                _register_envs()

            spec.loader.exec_module = exec_and_register  # this module's own loader instance
            return spec

    _sys.meta_path.insert(0, _AfterGymnasium())


_register_when_gymnasium_loads()

"""The object library: catalogue (metadata, lookup by name), procedural families, build, import.

Light on purpose: ``import sbgrasp.assets`` imports nothing heavy. Use
:func:`sbgrasp.assets.catalogue.load_catalogue` to look objects up; the
build (:mod:`sbgrasp.assets.build`) and import (:mod:`sbgrasp.assets.importer`)
pipelines load trimesh / manifold3d / open3d / coacd lazily.
"""

from __future__ import annotations

__all__ = ["load_catalogue"]


def load_catalogue(include_user: bool = True):
    """Shortcut for :func:`sbgrasp.assets.catalogue.load_catalogue`."""
    from sbgrasp.assets.catalogue import load_catalogue as _load

    return _load(include_user)

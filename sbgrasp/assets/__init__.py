"""The asset tools: procedural object families, the library build, user imports, the gallery.

They make what :mod:`sbgrasp.catalogue` reads (``sim_assets/objects`` and the user library)
and sit above the simulator, which checks stable poses and renders the gallery. The build
(:mod:`sbgrasp.assets.build`) and import (:mod:`sbgrasp.assets.importer`) pipelines load
trimesh / manifold3d / open3d / coacd lazily; ``import sbgrasp.assets`` imports nothing heavy.
"""

from __future__ import annotations

__all__ = ["load_catalogue"]


def load_catalogue(include_user: bool = True):
    """Shortcut for :func:`sbgrasp.catalogue.load_catalogue`."""
    from sbgrasp.catalogue import load_catalogue as _load

    return _load(include_user)

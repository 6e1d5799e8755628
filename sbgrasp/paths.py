"""Where sbgrasp finds its files: the shipped ``sim_assets`` tree and the user library.

``SBGRASP_ASSETS`` overrides the shipped asset root (default: ``sim_assets/`` beside
the package, as laid out in the repository and kept by an editable install);
``SBGRASP_USER_LIBRARY`` overrides the user object library (default:
``~/.local/share/sbgrasp/objects``), where ``sbgrasp assets import`` writes.
"""

from __future__ import annotations

import os
from pathlib import Path


class AssetNotFoundError(FileNotFoundError):
    """A robot, object or other asset file is missing."""


def assets_root() -> Path:
    """Root of the shipped asset tree (robots/, objects/)."""
    env = os.environ.get("SBGRASP_ASSETS")
    root = Path(env) if env else Path(__file__).resolve().parent.parent / "sim_assets"
    if not root.is_dir():
        raise AssetNotFoundError(
            f"sbgrasp asset folder not found at {root}. Install sbgrasp from a clone of the "
            "repository with `pip install -e .` or set SBGRASP_ASSETS to the sim_assets folder."
        )
    return root


def robots_dir() -> Path:
    """Folder with the Diana-7, gripper, table and bin URDFs."""
    return assets_root() / "robots"


def objects_dir() -> Path:
    """Folder of the shipped (procedurally built) object library."""
    return assets_root() / "objects"


def user_library_dir() -> Path:
    """Folder of user-imported objects (created on demand)."""
    env = os.environ.get("SBGRASP_USER_LIBRARY")
    return Path(env) if env else Path.home() / ".local" / "share" / "sbgrasp" / "objects"


def require_file(path: Path, what: str) -> Path:
    """Return ``path`` if it exists, else raise :class:`AssetNotFoundError` naming ``what``."""
    path = Path(path)
    if not path.is_file():
        raise AssetNotFoundError(f"{what} not found: {path}")
    return path

"""A small object library of primitive solids (boxes, cylinders), written like the shipped one.

For tests and smoke runs that must not depend on the procedural library being
built: :func:`write_primitive_library` writes ``<folder>/<name>/`` with
``visual.obj``, ``collision.obj`` (the same convex mesh), ``model.urdf`` and
``meta.json`` (one upright resting pose), and returns a
:class:`~sbgrasp.catalogue.Catalogue` of them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sbgrasp.catalogue import Catalogue, read_library
from sbgrasp.assets.meshes import obj_text
from sbgrasp.assets.urdf import urdf_text

#: name -> (kind, size in metres, scale class, split)
PRIMITIVES = {
    "prim_box_small": ("box", (0.030, 0.022, 0.020), "GSS", "seen"),
    "prim_box_medium": ("box", (0.060, 0.045, 0.035), "GDS", "seen"),
    "prim_cyl_medium": ("cylinder", (0.025, 0.070), "GDS", "seen"),
    "prim_box_tall": ("box", (0.040, 0.035, 0.070), "GDS", "seen"),
    "prim_cyl_thin": ("cylinder", (0.008, 0.060), "GSS", "seen"),
    "prim_box_flat": ("box", (0.080, 0.050, 0.025), "GDS", "similar"),
    "prim_cyl_small": ("cylinder", (0.012, 0.050), "GSS", "similar"),
    "prim_box_long": ("box", (0.090, 0.030, 0.030), "GDS", "novel"),
    "prim_cyl_wide": ("cylinder", (0.035, 0.045), "GDS", "novel"),
}


def primitive_mesh(kind: str, size):
    import trimesh

    if kind == "box":
        m = trimesh.creation.box(extents=size)
    elif kind == "cylinder":
        r, h = size
        m = trimesh.creation.cylinder(radius=r, height=h, sections=32)
    else:
        raise ValueError(f"unknown primitive kind {kind!r}")
    lo, hi = m.bounds
    m.apply_translation(-(lo + hi) / 2)
    return m


def write_primitive_library(folder: str | Path, names=None, density_kg_m3: float = 600.0) -> Catalogue:
    """Write the primitives (all, or ``names``) under ``folder`` and return their catalogue."""
    folder = Path(folder)
    for name in names or sorted(PRIMITIVES):
        kind, size, scale_class, split = PRIMITIVES[name]
        d = folder / name
        if (d / "meta.json").is_file():
            continue
        d.mkdir(parents=True, exist_ok=True)
        m = primitive_mesh(kind, size)
        vol = float(m.volume)
        mass = vol * density_kg_m3
        inertia = np.asarray(m.moment_inertia) * density_kg_m3
        text = obj_text(m.vertices, m.faces, f"primitive {name}")
        (d / "visual.obj").write_text(text)
        (d / "collision.obj").write_text(text)
        (d / "model.urdf").write_text(urdf_text(name, mass, np.asarray(m.center_mass), inertia))
        ext = m.extents
        meta = {
            "name": name, "family": name, "ycb_name": "", "scale_class": scale_class, "split": split,
            "bbox_m": [float(x) for x in ext], "mass_kg": mass, "volume_m3": vol, "friction": 0.8,
            "stable_poses": [{"quat_xyzw": [0.0, 0.0, 0.0, 1.0], "z_m": float(ext[2] / 2), "probability": 1.0}],
            "canonical": split == "seen",
        }
        (d / "meta.json").write_text(json.dumps(meta, indent=1))
    return Catalogue(read_library(folder))


def build_tiny_dataset(root: str | Path, config=None, progress: bool = False) -> Path:
    """The ``tiny`` preset generated on the primitive library under ``root`` (resumable, cached).

    Writes ``root/library`` (primitives), ``root/cache`` (label cache) and ``root/data``
    (the dataset); returns the dataset folder. Calling it again reuses everything.
    """
    from sbgrasp.data.generate import generate_dataset
    from sbgrasp.data.presets import preset

    root = Path(root)
    cat = write_primitive_library(root / "library")
    out = root / "data"
    generate_dataset(config or preset("tiny"), out, catalogue=cat, cache_dir=root / "cache", progress=progress,
                     log=lambda msg: None)
    return out

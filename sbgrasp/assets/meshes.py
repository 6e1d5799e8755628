"""One triangle mesh: reading and writing it, and the checks and fixes every object mesh gets.

Mesh I/O lives here and nowhere else: OBJ text (:func:`obj_text`, :func:`compound_obj_text`,
written with a fixed number of digits so rebuilt files are byte-identical), OBJ parsing
(:func:`read_obj_parts`, :func:`obj_vertices`), loading any mesh file with trimesh
(:func:`load_mesh`) and the manifold3d <-> trimesh conversions. Then the per-mesh steps of
the pipeline: :func:`check_solid`, :func:`centre_on_bbox`, :func:`limit_faces` and
:func:`mass_properties`.

Heavy libraries (trimesh, manifold3d, open3d) are imported inside the functions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

VISUAL_MAX_FACES = 5000


class MeshError(ValueError):
    """A mesh that the pipeline cannot turn into a simulation object."""


# --------------------------------------------------------------------------- reading and writing


def load_mesh(mesh_path: str | Path):
    """The triangle mesh in ``mesh_path`` (any format trimesh reads), unprocessed; ``ValueError`` if none."""
    import trimesh

    mesh = trimesh.load(str(mesh_path), force="mesh", process=False)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{mesh_path}: not a triangle mesh")
    return mesh


def obj_vertices(path: str | Path) -> np.ndarray:
    """(N, 3) the ``v`` records of an OBJ file, in file order."""
    verts = [line.split()[1:4] for line in Path(path).read_text(encoding="utf-8").splitlines() if line.startswith("v ")]
    return np.asarray(verts, dtype=np.float64).reshape(-1, 3)


def obj_text(vertices: np.ndarray, faces: np.ndarray, header: str = "", digits: int = 6) -> str:
    """Wavefront OBJ of one triangle mesh (1-based indices, ``digits`` decimals in metres)."""
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    fmt = f"v %.{digits}f %.{digits}f %.{digits}f"
    lines.extend(fmt % tuple(v) for v in np.asarray(vertices, dtype=np.float64))
    lines.extend("f %d %d %d" % tuple(f) for f in (np.asarray(faces, dtype=np.int64) + 1))
    return _clean_zeros("\n".join(lines) + "\n")


def compound_obj_text(parts: Sequence[tuple[np.ndarray, np.ndarray]], header: str = "", digits: int = 6) -> str:
    """Multi-part OBJ: one ``o``/``g`` group per convex hull, as PyBullet's V-HACD output.

    PyBullet turns each group into one convex hull of a compound collision shape.
    """
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    fmt = f"v %.{digits}f %.{digits}f %.{digits}f"
    base = 1
    for i, (v, f) in enumerate(parts):
        lines.append(f"o hull_{i:03d}")
        lines.append(f"g hull_{i:03d}")
        lines.extend(fmt % tuple(p) for p in np.asarray(v, dtype=np.float64))
        lines.extend("f %d %d %d" % tuple(t) for t in (np.asarray(f, dtype=np.int64) + base))
        base += len(v)
    return _clean_zeros("\n".join(lines) + "\n")


def _clean_zeros(text: str) -> str:
    # "-0.000000" -> "0.000000" so the files do not depend on the sign of rounding noise
    import re

    return re.sub(r"-(0\.0+)(?=[\s\n])", r"\1", text)


def read_obj_parts(path: str | Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """Parse a (multi-part) OBJ into [(vertices, faces 0-based)], one entry per ``o``/``g`` group.

    Only ``v`` and triangle/polygon ``f`` records are read (polygons fanned).
    """
    parts: list[tuple[list, list]] = []
    verts: list[list[float]] = []
    cur: list | None = None
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith(("o ", "g ")):
            if cur is None or cur:
                cur = []
                parts.append(([], cur))
        elif line.startswith("f "):
            if cur is None:
                cur = []
                parts.append(([], cur))
            idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            for k in range(1, len(idx) - 1):
                cur.append([idx[0], idx[k], idx[k + 1]])
    V = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    out = []
    for _, faces in parts:
        if not faces:
            continue
        F = np.asarray(faces, dtype=np.int64)
        used, inv = np.unique(F.ravel(), return_inverse=True)
        out.append((V[used], inv.reshape(-1, 3)))
    return out


def manifold_to_trimesh(m, scale: float = 1.0):
    """manifold3d.Manifold -> trimesh.Trimesh (positions only, ``scale`` applied)."""
    import trimesh

    mesh = m.to_mesh()
    v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3] * scale
    f = np.asarray(mesh.tri_verts, dtype=np.int64)
    return trimesh.Trimesh(v, f, process=False)


def trimesh_to_manifold(tm):
    import manifold3d as mf

    mesh = mf.Mesh(np.ascontiguousarray(tm.vertices, dtype=np.float32), np.ascontiguousarray(tm.faces, dtype=np.uint32))
    return mf.Manifold(mesh)


def check_solid(tm, what: str) -> None:
    """Raise :class:`MeshError` unless ``tm`` is a watertight, positive-volume mesh."""
    if len(tm.faces) == 0:
        raise MeshError(f"{what}: the mesh has no faces")
    if not tm.is_watertight:
        raise MeshError(f"{what}: the mesh is not watertight")
    if not tm.is_winding_consistent:
        raise MeshError(f"{what}: inconsistent face winding")
    vol = float(tm.volume)
    if not np.isfinite(vol) or vol <= 1e-12:
        raise MeshError(f"{what}: the mesh encloses no volume ({vol:.3g} m^3)")


def centre_on_bbox(tm):
    lo, hi = tm.bounds
    tm = tm.copy()
    tm.apply_translation(-(lo + hi) / 2.0)
    return tm


def limit_faces(tm, max_faces: int = VISUAL_MAX_FACES):
    """Simplify (manifold-preserving) until at most ``max_faces`` faces."""
    if len(tm.faces) <= max_faces:
        return tm
    m = trimesh_to_manifold(tm)
    if not m.is_empty():
        ext = float(np.max(tm.extents))
        tol = ext * 5e-4
        for _ in range(14):
            s = m.simplify(tol)
            if s.num_tri() <= max_faces:
                break
            tol *= 1.6
        out = manifold_to_trimesh(s)
        if out.is_watertight and out.volume > 0:
            return out
    # not a strict 2-manifold for manifold3d (e.g. an imported mesh): quadric decimation with open3d
    import trimesh

    from sbgrasp.core.open3d_import import load_open3d

    o3d = load_open3d()

    o = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(tm.vertices)), o3d.utility.Vector3iVector(np.asarray(tm.faces)))
    o = o.simplify_quadric_decimation(int(max_faces))
    out = trimesh.Trimesh(np.asarray(o.vertices), np.asarray(o.triangles), process=True)
    if out.is_watertight and out.volume > 0:
        return out
    return tm


def mass_properties(tm, mass_kg: float) -> dict:
    """Centre of mass and inertia tensor (about the COM, object axes) for a uniform solid of ``mass_kg``."""
    vol = float(tm.volume)
    density = mass_kg / vol
    mp = tm.mass_properties  # unit density
    com = np.asarray(mp["center_mass"], dtype=np.float64)
    inertia = np.asarray(mp["inertia"], dtype=np.float64) * density
    inertia = 0.5 * (inertia + inertia.T)
    return {"volume_m3": vol, "density_kg_m3": density, "com_m": com, "inertia_kg_m2": inertia}

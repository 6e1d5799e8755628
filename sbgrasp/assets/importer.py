"""Import a user mesh (OBJ, STL, PLY, GLB/GLTF) into the user object library.

The pipeline is the one that builds the shipped library
(:func:`sbgrasp.assets.build.write_object`): the mesh is read, its units are
guessed from its size (or given), it is repaired until watertight, decomposed
with CoACD for collision, and written with a URDF and ``meta.json`` under
:func:`sbgrasp.paths.user_library_dir`, where :func:`load_catalogue` finds it
(split ``user``).

Repair, in order: drop non-finite vertices, merge duplicate vertices, drop
degenerate and duplicate faces, fix winding and normals, fill holes (small
ones with trimesh, larger boundary loops with a fan around their centroid).
A mesh that is still not watertight is voxel-remeshed (level set of the
filled voxel occupancy) or, failing that, replaced by its convex hull; both
print a warning. Meshes that cannot become a solid raise
:class:`MeshImportError`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

SUPPORTED_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
UNIT_FACTORS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
DEFAULT_DENSITY_KG_M3 = 500.0
DEFAULT_FRICTION = 0.8
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")


class MeshImportError(ValueError):
    """The mesh cannot be imported (unreadable, empty, degenerate, flat, name clash...)."""


@dataclass
class ImportReport:
    name: str
    folder: Path
    units: str
    units_guessed: bool
    units_reason: str
    scale: float
    bbox_m: tuple
    mass_kg: float
    mass_from_density: bool
    volume_m3: float
    scale_class: str
    n_hulls: int
    collision_volume_ratio: float
    repairs: list = field(default_factory=list)
    warnings: list = field(default_factory=list)

    def lines(self) -> list[str]:
        dims = " x ".join(f"{v * 1000:.1f}" for v in self.bbox_m)
        out = [
            f"imported {self.name!r} -> {self.folder}",
            f"  units: {self.units} ({'guessed: ' + self.units_reason if self.units_guessed else 'given'}), scale {self.scale:g}",
            f"  size: {dims} mm, volume {self.volume_m3 * 1e6:.1f} cm^3, mass {self.mass_kg * 1000:.1f} g"
            + (f" (default density {DEFAULT_DENSITY_KG_M3:.0f} kg/m^3; set --mass)" if self.mass_from_density else ""),
            f"  scale class: {self.scale_class}; collision: {self.n_hulls} convex hulls, volume ratio {self.collision_volume_ratio:.3f}",
        ]
        if self.repairs:
            out.append("  repairs: " + "; ".join(self.repairs))
        out.extend(f"  WARNING: {w}" for w in self.warnings)
        return out


# --------------------------------------------------------------------------- reading


def load_mesh_file(path: str | Path):
    """Read a mesh file into one ``trimesh.Trimesh`` (scenes are concatenated); raise MeshImportError."""
    import trimesh

    path = Path(path)
    if not path.exists():
        raise MeshImportError(f"mesh file not found: {path}")
    if not path.is_file():
        raise MeshImportError(f"not a file: {path}")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise MeshImportError(f"unsupported mesh format {suffix!r} ({path.name}); use one of {', '.join(SUPPORTED_SUFFIXES)}")
    if path.stat().st_size == 0:
        raise MeshImportError(f"empty file: {path}")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds of errors on garbage
        raise MeshImportError(f"could not read {path.name} as {suffix[1:].upper()}: {type(exc).__name__}: {exc}") from exc
    if isinstance(loaded, trimesh.Scene):  # force="mesh" of an empty scene
        geoms = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise MeshImportError(f"{path.name} contains no triangle mesh")
        loaded = trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshImportError(f"{path.name} contains no triangle mesh (got {type(loaded).__name__})")
    if len(loaded.vertices) == 0 or len(loaded.faces) == 0:
        raise MeshImportError(f"{path.name} contains no triangles")
    return trimesh.Trimesh(np.asarray(loaded.vertices, dtype=np.float64), np.asarray(loaded.faces, dtype=np.int64), process=False)


def guess_units(max_extent: float) -> tuple[str, str]:
    """Unit of a mesh from its largest extent (in file units), assuming a 3 cm - 3 m object.

    < 3 -> metres; 3 - 30 -> centimetres; >= 30 -> millimetres. Ambiguous for
    small objects modelled in mm (a 25 mm nut reads as 25 cm): pass the units.
    """
    e = float(max_extent)
    if e < 3.0:
        unit = "m"
    elif e < 30.0:
        unit = "cm"
    else:
        unit = "mm"
    return unit, f"largest extent {e:g} file units -> {unit} ({e * UNIT_FACTORS[unit] * 1000:.0f} mm)"


# --------------------------------------------------------------------------- repair


def _boundary_loops(faces: np.ndarray) -> list[list[int]] | None:
    """Closed loops of boundary edges as directed vertex lists (None if the boundary is not simple)."""
    e = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(e, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = e[counts[inv.ravel()] == 1]
    if len(boundary) == 0:
        return []
    nxt: dict[int, int] = {}
    for u, v in boundary:
        if int(u) in nxt:
            return None
        nxt[int(u)] = int(v)
    loops, seen = [], set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop, cur = [], start
        while cur not in seen:
            seen.add(cur)
            loop.append(cur)
            if cur not in nxt:
                return None
            cur = nxt[cur]
        if cur != start:
            return None
        loops.append(loop)
    return loops


def fill_boundary_loops(tm):
    """Close every boundary loop with a fan around its centroid (winding matched to the loop)."""
    import trimesh

    loops = _boundary_loops(np.asarray(tm.faces))
    if not loops:
        return tm, 0
    V = [np.asarray(tm.vertices)]
    F = [np.asarray(tm.faces)]
    n = len(tm.vertices)
    for loop in loops:
        c = np.asarray(tm.vertices)[loop].mean(axis=0)
        V.append(c[None])
        ci = n
        n += 1
        tri = [[loop[(i + 1) % len(loop)], loop[i], ci] for i in range(len(loop))]
        F.append(np.asarray(tri, dtype=np.int64))
    return trimesh.Trimesh(np.vstack(V), np.vstack(F), process=False), len(loops)


def _flatness(vertices: np.ndarray) -> float:
    """Smallest / largest principal extent of the vertex cloud (0 for a planar mesh)."""
    v = vertices - vertices.mean(axis=0)
    s = np.linalg.svd(v, compute_uv=False)
    return float(s[-1] / s[0]) if s[0] > 0 else 0.0


def voxel_remesh(tm, resolution: int = 32):
    """Watertight remesh: filled voxel occupancy -> smoothed field -> manifold level set."""
    import manifold3d as mf
    from scipy import ndimage

    ext = float(np.max(tm.extents))
    pitch = ext / resolution
    vox = tm.voxelized(pitch).fill()
    occ = np.pad(vox.matrix.astype(np.float64), 2)
    field_ = ndimage.gaussian_filter(occ, 0.7) - 0.75  # surface voxels are filled: move the level inwards
    T = np.asarray(vox.transform)
    origin = T[:3, 3] - 2 * pitch

    def sdf(x, y, z):
        idx = (np.array([x, y, z]) - origin) / pitch
        return float(ndimage.map_coordinates(field_, idx.reshape(3, 1), order=1, mode="constant", cval=-0.75)[0])

    lo = origin - pitch
    hi = origin + (np.array(occ.shape) + 1) * pitch
    m = mf.Manifold.level_set(sdf, [*lo, *hi], pitch * 1.2)
    from sbgrasp.assets.build import manifold_to_trimesh

    out = manifold_to_trimesh(m)
    if len(out.faces) == 0:
        raise MeshImportError("voxel remesh produced an empty mesh")
    return out


def repair_mesh(tm, log: Callable[[str], None] | None = None):
    """Return (watertight mesh, repairs done, warnings); raise MeshImportError if impossible."""
    import trimesh

    repairs, warnings = [], []
    V = np.asarray(tm.vertices, dtype=np.float64)
    F = np.asarray(tm.faces, dtype=np.int64)
    finite = np.all(np.isfinite(V), axis=1)
    if not finite.all():
        keep = np.all(finite[F], axis=1)
        F = F[keep]
        repairs.append(f"dropped {int((~finite).sum())} non-finite vertices")
    tm = trimesh.Trimesh(V, F, process=False)
    if len(tm.faces) == 0:
        raise MeshImportError("the mesh has no valid triangles")
    nv = len(tm.vertices)
    tm.merge_vertices(merge_tex=True, merge_norm=True)
    if len(tm.vertices) < nv:
        repairs.append(f"merged {nv - len(tm.vertices)} duplicate vertices")
    nf = len(tm.faces)
    tm.update_faces(tm.nondegenerate_faces())
    tm.update_faces(tm.unique_faces())
    tm.remove_unreferenced_vertices()
    if len(tm.faces) < nf:
        repairs.append(f"removed {nf - len(tm.faces)} degenerate/duplicate faces")
    if len(tm.faces) < 4:
        raise MeshImportError(f"the mesh is degenerate: only {len(tm.faces)} valid triangle(s)")
    if float(np.min(tm.extents)) <= 0 or _flatness(np.asarray(tm.vertices)) < 1e-4:
        raise MeshImportError("the mesh is flat (zero thickness): it encloses no volume")
    if not tm.is_winding_consistent or not tm.is_watertight:
        trimesh.repair.fix_winding(tm)
    if not tm.is_watertight:
        before = len(tm.faces)
        trimesh.repair.fill_holes(tm)
        if len(tm.faces) > before:
            repairs.append(f"filled small holes ({len(tm.faces) - before} faces)")
    if not tm.is_watertight:
        filled, n = fill_boundary_loops(tm)
        if n and filled.is_watertight:
            tm = filled
            repairs.append(f"closed {n} open boundary loop(s)")
    if tm.is_watertight:
        trimesh.repair.fix_normals(tm, multibody=True)
        if tm.volume < 0:
            tm.invert()
        if tm.volume > 0:
            repairs.append("fixed winding / normals")
    if not (tm.is_watertight and tm.is_winding_consistent and tm.volume > 0):
        try:
            tm2 = voxel_remesh(tm)
            if not (tm2.is_watertight and tm2.volume > 0):
                raise MeshImportError("voxel remesh not watertight")
            warnings.append("mesh could not be closed; replaced by a voxel remesh (detail below ~2% of its size is lost)")
            tm = tm2
        except Exception as exc:
            try:
                tm = tm.convex_hull
            except Exception as exc2:
                raise MeshImportError(f"the mesh cannot be made watertight ({exc}; convex hull failed: {exc2})") from exc2
            warnings.append(f"mesh could not be closed ({exc}); replaced by its convex hull")
    vol = float(tm.volume)
    if not np.isfinite(vol) or vol <= 0:
        raise MeshImportError("the mesh encloses no volume")
    if log:
        for w in warnings:
            log(f"WARNING: {w}")
    return tm, repairs, warnings


def classify_scale(extents_m) -> str:
    """Scale class from the box: GSS if the two smallest sides are < 40 mm, large if all > 40 mm, else GDS."""
    e = np.sort(np.asarray(extents_m, dtype=np.float64))
    if e[1] < 0.04:
        return "GSS"
    if e[0] > 0.04:
        return "large"
    return "GDS"


# --------------------------------------------------------------------------- import


def import_mesh(
    path: str | Path,
    name: str,
    *,
    mass_kg: float | None = None,
    scale: float = 1.0,
    units: str = "auto",
    friction: float = DEFAULT_FRICTION,
    force: bool = False,
    scale_class: str | None = None,
    ycb_name: str = "",
    library: Path | None = None,
    log: Callable[[str], None] | None = None,
) -> ImportReport:
    """Import one mesh file as object ``name`` into the user library; return a report."""
    from sbgrasp.assets.build import COACD_SETTINGS, check_solid, write_object
    from sbgrasp.assets.catalogue import SCALE_CLASSES, clear_cache, read_library
    from sbgrasp.paths import objects_dir, user_library_dir

    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise MeshImportError(f"invalid object name {name!r}: use letters, digits, '_', '-', '.' (max 64, no leading symbol)")
    if units not in ("auto", *UNIT_FACTORS):
        raise MeshImportError(f"unknown units {units!r}; use auto, m, cm or mm")
    if not (np.isfinite(scale) and scale > 0):
        raise MeshImportError(f"scale must be a positive number, got {scale}")
    if mass_kg is not None and not (np.isfinite(mass_kg) and mass_kg > 0):
        raise MeshImportError(f"mass must be a positive number of kg, got {mass_kg}")
    if not (np.isfinite(friction) and friction >= 0):
        raise MeshImportError(f"friction must be >= 0, got {friction}")
    if scale_class is not None and scale_class not in SCALE_CLASSES:
        raise MeshImportError(f"unknown scale class {scale_class!r}; use one of {SCALE_CLASSES}")
    try:
        shipped = {o.name for o in read_library(objects_dir())}
    except Exception:
        shipped = set()
    if name in shipped and not force:
        raise MeshImportError(f"{name!r} is a shipped object; choose another name or pass --force to shadow it")

    tm = load_mesh_file(path)
    ext_file = float(np.max(np.ptp(np.asarray(tm.vertices)[np.all(np.isfinite(tm.vertices), axis=1)], axis=0))) if len(tm.vertices) else 0.0
    if not np.isfinite(ext_file) or ext_file <= 0:
        raise MeshImportError(f"{Path(path).name}: degenerate mesh (all vertices coincide)")
    if units == "auto":
        unit, reason = guess_units(ext_file)
        guessed = True
    else:
        unit, reason, guessed = units, "given", False
    factor = UNIT_FACTORS[unit] * float(scale)
    tm = tm.copy()
    tm.apply_scale(factor)
    tm, repairs, warnings = repair_mesh(tm, log=None)
    try:
        check_solid(tm, name)
    except ValueError as exc:
        raise MeshImportError(str(exc)) from exc
    ext = np.sort(tm.extents)
    if ext[-1] > 2.0 or ext[-1] < 0.002:
        warnings.append(f"unusual size {ext[-1] * 1000:.1f} mm for a graspable object; check --units / --scale")
    vol = float(tm.volume)
    from_density = mass_kg is None
    mass = float(mass_kg) if mass_kg is not None else DEFAULT_DENSITY_KG_M3 * vol
    cls = scale_class or classify_scale(tm.extents)
    lib = Path(library) if library is not None else user_library_dir()
    lib.mkdir(parents=True, exist_ok=True)
    folder = lib / name
    if folder.exists():
        warnings.append(f"replaced the existing user object {name!r}")
    meta = write_object(
        tm, folder, name=name, family=name, ycb_name=ycb_name, scale_class=cls, split="user", canonical=True,
        mass_kg=mass, friction=float(friction), rgba=(0.6, 0.6, 0.65, 1.0), coacd_settings=dict(COACD_SETTINGS),
        extra_meta={"source": {"file": str(Path(path).resolve()), "units": unit, "units_guessed": guessed,
                               "scale": float(scale), "repairs": repairs, "warnings": warnings}},
    )
    clear_cache()
    report = ImportReport(
        name=name, folder=folder, units=unit, units_guessed=guessed, units_reason=reason, scale=float(scale),
        bbox_m=tuple(meta["bbox_m"]), mass_kg=mass, mass_from_density=from_density, volume_m3=meta["volume_m3"],
        scale_class=cls, n_hulls=meta["collision"]["n_hulls"], collision_volume_ratio=meta["collision"]["volume_ratio"],
        repairs=repairs, warnings=warnings,
    )
    if log:
        for line in report.lines():
            log(line)
    return report

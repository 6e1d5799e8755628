"""Import a user mesh (OBJ, STL, PLY, GLB/GLTF) into the user object library.

The pipeline is the one that builds the shipped library
(:func:`sbgrasp.assets.build.write_object`): the mesh is read, its units are
guessed from its size (or given), it is repaired until watertight, decomposed
with CoACD for collision, and written with a URDF and ``meta.json`` under
:func:`sbgrasp.paths.user_library_dir`, where :func:`load_catalogue` finds it
(split ``user``).

Validation comes first (:func:`validate_mesh`): face indices in range, unreferenced
vertices dropped, non-finite (NaN / inf) vertices counted (a mesh with no finite
triangle is refused), and the size checked in metres once the units are known
(:func:`check_extent_m`: larger than 100 m or smaller than 0.1 mm is refused, naming
the stray vertices when a few lie absurdly far from the rest).

Repair, in order: drop non-finite vertices, merge duplicate vertices, drop
degenerate and duplicate faces, fix winding and normals, fill holes (small
ones with trimesh, larger boundary loops with a fan around their centroid).
A mesh that is still not watertight is voxel-remeshed (level set of the
filled voxel occupancy) or, failing that, replaced by its convex hull; both
print a warning. Meshes that cannot become a solid raise
:class:`MeshImportError`.

Collision: the decomposition's volume is compared with the mesh's; the shipped
library keeps it within 0.97-1.11, and an import outside
:data:`COLLISION_RATIO_RANGE` gets a warning with the ratio (too fat: grasps fail on
collision geometry that is not there, typically thin parts inflated by CoACD's
remeshing). ``collision="fine"`` (``--collision fine``) decomposes with
:data:`FINE_COACD_SETTINGS` (lower concavity threshold, finer remeshing, more hulls;
slower); ``coacd_settings`` overrides single CoACD parameters.
"""

from __future__ import annotations

import json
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

#: sizes (largest extent, metres) outside this range are refused: not a mistake to repair
MIN_EXTENT_M = 1e-4
MAX_EXTENT_M = 100.0
#: a vertex this many times farther from the median vertex than the median distance is "stray"
STRAY_FACTOR = 1000.0
#: collision / mesh volume outside this range gets a warning (the shipped library: 0.97-1.11)
COLLISION_RATIO_RANGE = (0.9, 1.15)
#: CoACD overrides of ``collision="fine"``: concavity threshold 0.05 -> 0.02, remeshing voxel
#: resolution 40 -> 100 (keeps thin parts thin when CoACD remeshes a non-manifold input), up to
#: 48 hulls. Measured on a scissor-like part (30 mm ring, 2 mm blade; tests/test_import.py): volume
#: ratio 1.17 -> 1.07, and 2.09 -> 1.43 when CoACD remeshes the input (up to twice as slow).
FINE_COACD_SETTINGS: dict = {"threshold": 0.02, "preprocess_resolution": 100, "max_convex_hull": 48}
COLLISION_PRESETS = ("default", "fine")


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
    collision: str = "default"

    def lines(self) -> list[str]:
        dims = " x ".join(f"{v * 1000:.1f}" for v in self.bbox_m)
        out = [
            f"imported {self.name!r} -> {self.folder}",
            f"  units: {self.units} ({'guessed: ' + self.units_reason if self.units_guessed else 'given'}), scale {self.scale:g}",
            f"  size: {dims} mm, volume {self.volume_m3 * 1e6:.1f} cm^3, mass {self.mass_kg * 1000:.1f} g"
            + (f" (default density {DEFAULT_DENSITY_KG_M3:.0f} kg/m^3; set --mass)" if self.mass_from_density else ""),
            f"  scale class: {self.scale_class}; collision ({self.collision}): {self.n_hulls} convex hulls, "
            f"volume ratio {self.collision_volume_ratio:.3f}",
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


# --------------------------------------------------------------------------- validation


def _fmt_vertex(v) -> str:
    return "(" + ", ".join(f"{float(x):.3g}" for x in v) + ")"


def stray_vertices(vertices: np.ndarray, factor: float = STRAY_FACTOR) -> np.ndarray:
    """Indices of finite vertices more than ``factor`` x the median distance from the median vertex."""
    V = np.asarray(vertices, dtype=np.float64)
    if len(V) < 3:
        return np.zeros(0, dtype=np.int64)
    with np.errstate(all="ignore"):
        d = np.linalg.norm(V - np.median(V, axis=0), axis=1)
    d = np.where(np.isfinite(d), d, np.inf)
    ref = float(np.median(d))
    if not np.isfinite(ref):
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(d > factor * max(ref, 1e-300))


def validate_mesh(tm, what: str = "the mesh"):
    """Check a freshly read mesh before anything else; return (mesh, repairs, warnings).

    Raises :class:`MeshImportError` naming what is wrong: face indices out of range, no
    finite vertex, no triangle with three finite corners. Unreferenced vertices are dropped
    (they would distort the size and so the unit guess); triangles with a non-finite corner
    are left for :func:`repair_mesh` to drop, with a warning when they are many.
    """
    import trimesh

    V = np.asarray(tm.vertices, dtype=np.float64)
    F = np.asarray(tm.faces, dtype=np.int64)
    repairs, warnings = [], []
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise MeshImportError(f"{what}: no triangles")
    if F.min() < 0 or F.max() >= len(V):
        bad = int(np.sum(np.any((F < 0) | (F >= len(V)), axis=1)))
        raise MeshImportError(f"{what}: {bad} triangle(s) use vertex indices outside 0..{len(V) - 1}")
    used = np.unique(F)
    if len(used) < len(V):
        repairs.append(f"dropped {len(V) - len(used)} vertices no triangle uses")
        remap = np.full(len(V), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        V, F = V[used], remap[F]
    finite = np.all(np.isfinite(V), axis=1)
    n_bad = int((~finite).sum())
    if n_bad == len(V):
        raise MeshImportError(f"{what}: all {len(V)} vertices are non-finite (NaN or inf): the file holds no geometry")
    if n_bad:
        good_faces = int(np.all(finite[F], axis=1).sum())
        if good_faces == 0:
            raise MeshImportError(f"{what}: {n_bad} of {len(V)} vertices are non-finite (NaN or inf) "
                                  "and every triangle uses one")
        lost = len(F) - good_faces
        if lost > max(2, 0.01 * len(F)):
            warnings.append(f"{n_bad} of {len(V)} vertices are non-finite (NaN or inf): {lost} of {len(F)} "
                            "triangles dropped, check the result")
    return trimesh.Trimesh(V, F, process=False), repairs, warnings


def check_extent_m(vertices: np.ndarray, factor: float, unit: str, guessed: bool, what: str = "the mesh") -> None:
    """Refuse a mesh whose size in metres is absurd; name the stray vertices if a few cause it."""
    V = np.asarray(vertices, dtype=np.float64)
    V = V[np.all(np.isfinite(V), axis=1)]
    with np.errstate(all="ignore"):
        ext_file = float(np.max(np.ptp(V, axis=0))) if len(V) else 0.0
        ext_m = ext_file * factor
    if np.isfinite(ext_m) and MIN_EXTENT_M <= ext_m <= MAX_EXTENT_M:
        return
    how = f"{unit}, {'guessed' if guessed else 'given'}"
    size = f"{ext_m:.3g} m" if np.isfinite(ext_m) else "beyond floating point range"
    msg = f"{what}: absurd size, largest extent {size} ({ext_file:.3g} file units in {how})"
    stray = stray_vertices(V)
    if 0 < len(stray) <= max(3, len(V) // 100):
        msg += (f": {len(stray)} vertex(es) lie absurdly far from the others, e.g. {_fmt_vertex(V[stray[0]])} "
                f"(the others are within {float(np.max(np.ptp(np.delete(V, stray, axis=0), axis=0))):.3g} "
                "file units); fix or delete them in the file")
    elif ext_m > MAX_EXTENT_M:
        msg += f"; sbgrasp objects are at most {MAX_EXTENT_M:g} m: check --units / --scale"
    else:
        msg += f"; the smallest sbgrasp object is {MIN_EXTENT_M * 1000:g} mm: check --units / --scale"
    raise MeshImportError(msg)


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
    from sbgrasp.assets.meshes import manifold_to_trimesh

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
    tm.remove_unreferenced_vertices()  # the dropped non-finite ones (merging them warns)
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
    flat = _flatness(np.asarray(tm.vertices))
    if float(np.min(tm.extents)) <= 0 or flat < 1e-4:
        raise MeshImportError(f"the mesh is flat: its thinnest principal extent is {flat:.2g} x its largest "
                              f"({np.max(tm.extents) * 1000:.3g} mm), so it encloses no volume")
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


def coacd_settings_for(collision: str = "default", overrides: dict | None = None) -> dict:
    """The CoACD settings of an import: the library's, the ``fine`` preset on top, then ``overrides``."""
    from sbgrasp.assets.hulls import COACD_SETTINGS

    if collision not in COLLISION_PRESETS:
        raise MeshImportError(f"unknown collision preset {collision!r}; use one of {', '.join(COLLISION_PRESETS)}")
    settings = dict(COACD_SETTINGS)
    if collision == "fine":
        settings.update(FINE_COACD_SETTINGS)
    for key, value in (overrides or {}).items():
        if key not in COACD_SETTINGS:
            raise MeshImportError(f"unknown CoACD setting {key!r}; known: {', '.join(sorted(COACD_SETTINGS))}")
        ref = COACD_SETTINGS[key]
        if isinstance(ref, bool):
            ok = isinstance(value, bool)
        elif isinstance(ref, (int, float)):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and bool(np.isfinite(value))
            if isinstance(ref, int) and ok:
                ok = float(value).is_integer()
                value = int(value) if ok else value
        else:
            ok = isinstance(value, type(ref))
        if not ok:
            raise MeshImportError(f"CoACD setting {key}={value!r}: expected a {type(ref).__name__} like {ref!r}")
        settings[key] = value
    if not 0.01 <= float(settings["threshold"]) <= 1.0:
        raise MeshImportError(f"CoACD threshold must be within 0.01-1 (lower = finer), got {settings['threshold']}")
    if not 20 <= int(settings["preprocess_resolution"]) <= 200:
        raise MeshImportError(f"CoACD preprocess_resolution must be within 20-200, got {settings['preprocess_resolution']}")
    if int(settings["max_convex_hull"]) < 1 and int(settings["max_convex_hull"]) != -1:
        raise MeshImportError(f"CoACD max_convex_hull must be >= 1 (or -1: no limit), got {settings['max_convex_hull']}")
    return settings


def collision_ratio_warning(ratio: float, collision: str = "default") -> str | None:
    """The warning for a collision / mesh volume ratio outside :data:`COLLISION_RATIO_RANGE` (None inside)."""
    lo, hi = COLLISION_RATIO_RANGE
    if not np.isfinite(ratio):
        return f"collision volume ratio is {ratio}: the convex decomposition is broken"
    if lo <= ratio <= hi:
        return None
    finer = ("; re-import with --collision fine (import_mesh(..., collision='fine')) for a finer decomposition"
             if collision != "fine" else
             "; even the fine decomposition is off: try a lower CoACD threshold (--coacd-threshold 0.01), "
             "or make the mesh a clean 2-manifold (CoACD remeshes other inputs, which thickens thin parts)")
    if ratio > hi:
        return (f"collision hulls are {ratio:.2f}x the mesh volume (shipped objects: 0.97-1.11): the object "
                f"collides where it has no surface, so grasps near thin parts and openings can fail{finer}")
    return (f"collision hulls are only {ratio:.2f}x the mesh volume (shipped objects: 0.97-1.11): parts of the "
            f"object have no collision geometry{finer}")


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
    collision: str = "default",
    coacd_settings: dict | None = None,
    log: Callable[[str], None] | None = None,
) -> ImportReport:
    """Import one mesh file as object ``name`` into the user library; return a report.

    ``collision``: ``"default"`` (the shipped library's CoACD settings) or ``"fine"``
    (:data:`FINE_COACD_SETTINGS` on top); ``coacd_settings``: single CoACD parameters
    on top of that (e.g. ``{"threshold": 0.01}``). A collision / mesh volume ratio
    outside :data:`COLLISION_RATIO_RANGE` adds a warning to the report.
    """
    from sbgrasp.assets.build import write_object
    from sbgrasp.assets.meshes import check_solid
    from sbgrasp.catalogue import META_FILE, SCALE_CLASSES, clear_cache, read_library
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
    settings = coacd_settings_for(collision, coacd_settings)
    try:
        shipped = {o.name for o in read_library(objects_dir())}
    except Exception:
        shipped = set()
    if name in shipped and not force:
        raise MeshImportError(f"{name!r} is a shipped object; choose another name or pass --force to shadow it")

    fname = Path(path).name
    tm = load_mesh_file(path)
    tm, repairs, warnings = validate_mesh(tm, fname)
    V = np.asarray(tm.vertices)
    Vf = V[np.all(np.isfinite(V), axis=1)]
    with np.errstate(all="ignore"):
        ext_file = float(np.max(np.ptp(Vf, axis=0)))
    if ext_file == 0:
        raise MeshImportError(f"{fname}: degenerate mesh (all vertices coincide)")
    if units == "auto":
        unit, reason = guess_units(ext_file) if np.isfinite(ext_file) else ("mm", "largest extent overflows")
        guessed = True
    else:
        unit, reason, guessed = units, "given", False
    factor = UNIT_FACTORS[unit] * float(scale)
    check_extent_m(Vf, factor, unit, guessed, fname)
    tm = tm.copy()
    tm.apply_scale(factor)
    tm, more_repairs, more_warnings = repair_mesh(tm, log=None)
    repairs += more_repairs
    warnings += more_warnings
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
    source = {"file": str(Path(path).resolve()), "units": unit, "units_guessed": guessed, "scale": float(scale),
              "collision": collision, "repairs": repairs, "warnings": warnings}
    meta = write_object(
        tm, folder, name=name, family=name, ycb_name=ycb_name, scale_class=cls, split="user", canonical=True,
        mass_kg=mass, friction=float(friction), rgba=(0.6, 0.6, 0.65, 1.0), coacd_settings=settings,
        extra_meta={"source": source},
    )
    ratio = float(meta["collision"]["volume_ratio"])
    w = collision_ratio_warning(ratio, collision)
    if w:
        warnings.append(w)  # the same list as meta["source"]["warnings"]: rewrite meta.json with it
        (folder / META_FILE).write_text(json.dumps(meta, indent=1) + "\n")
    clear_cache()
    report = ImportReport(
        name=name, folder=folder, units=unit, units_guessed=guessed, units_reason=reason, scale=float(scale),
        bbox_m=tuple(meta["bbox_m"]), mass_kg=mass, mass_from_density=from_density, volume_m3=meta["volume_m3"],
        scale_class=cls, n_hulls=meta["collision"]["n_hulls"], collision_volume_ratio=ratio,
        repairs=repairs, warnings=warnings, collision=collision,
    )
    if log:
        for line in report.lines():
            log(line)
    return report

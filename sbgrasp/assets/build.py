"""Build the shipped object library (``sim_assets/objects``) from the procedural families.

For every object: generate the watertight mesh (:mod:`sbgrasp.assets.families`),
centre it on its bounding box, compute mass properties with the density that
gives the family's real mass, decompose it with CoACD into convex hulls for
collision, find its stable resting poses, and write ``visual.obj``,
``collision.obj``, ``model.urdf`` and ``meta.json``. A ``manifest.json`` lists
the build settings and the sha256 of every file. Everything is deterministic
from :data:`SEED`; only the timings in the manifest change between builds.

The same per-mesh pipeline (:func:`write_object`) serves user imports
(:mod:`sbgrasp.assets.importer`).

The steps live in their own modules: :mod:`~sbgrasp.assets.meshes` (mesh I/O and the
per-mesh checks), :mod:`~sbgrasp.assets.hulls` (convex decomposition, with CoACD run by
:mod:`~sbgrasp.assets.coacd_server`), :mod:`~sbgrasp.assets.stable_poses` and
:mod:`~sbgrasp.assets.pose_check` (resting poses, checked in PyBullet),
:mod:`~sbgrasp.assets.urdf` and :mod:`~sbgrasp.assets.manifest`; this module holds the
object list, the per-object pipeline and the library build. Heavy libraries (trimesh,
open3d, coacd, manifold3d) are imported inside the functions.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from sbgrasp.assets.hulls import (
    COACD_SETTINGS,
    PIECE_BISECT_RATIO,
    PIECE_DIRECT_RATIO,
    SINGLE_HULL_MAX_VERTICES,
    SINGLE_HULL_RATIO,
    convex_decomposition,
    convex_hull,
    decimate_hull,
    hulls_union_volume,
    precut_pieces,
)
from sbgrasp.assets.manifest import write_manifest
from sbgrasp.assets.meshes import (
    VISUAL_MAX_FACES,
    centre_on_bbox,
    check_solid,
    compound_obj_text,
    limit_faces,
    manifold_to_trimesh,
    mass_properties,
    obj_text,
)
from sbgrasp.assets.pose_check import check_poses_in_sim
from sbgrasp.assets.stable_poses import STABLE_POSE_SETTINGS, finalize_poses, pose_candidates
from sbgrasp.assets.urdf import urdf_text
from sbgrasp.catalogue import MANIFEST_FILE, META_FILE

SEED = 2022
N_VARIANTS = 2
NOVEL_FRACTION = 0.22
OBJ_DIGITS = 5  # 10 micrometre resolution in the OBJ files


# --------------------------------------------------------------------------- object list


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    family: str
    variant: int
    split: str

    @property
    def canonical(self) -> bool:
        return self.variant == 0


def novel_families(seed: int = SEED, fraction: float = NOVEL_FRACTION) -> list[str]:
    """Held-out families: per scale class, the first ``round(fraction * n)`` by seeded hash order."""
    from sbgrasp.assets.families import FAMILIES

    out = []
    for cls in ("GSS", "GDS", "large"):
        names = sorted(f.name for f in FAMILIES if f.scale_class == cls)
        order = sorted(names, key=lambda n: hashlib.sha256(f"{seed}:{n}".encode()).hexdigest())
        k = max(1, int(round(fraction * len(names))))
        out.extend(order[:k])
    return sorted(out)


def object_specs(seed: int = SEED, n_variants: int = N_VARIANTS) -> list[ObjectSpec]:
    """Every object of the library, sorted by name."""
    from sbgrasp.assets.families import FAMILIES

    novel = set(novel_families(seed))
    specs = []
    for fam in FAMILIES:
        for v in range(n_variants + 1):
            name = fam.name if v == 0 else f"{fam.name}_v{v}"
            split = "novel" if fam.name in novel else ("seen" if v == 0 else "similar")
            specs.append(ObjectSpec(name, fam.name, v, split))
    return sorted(specs, key=lambda s: s.name)


# --------------------------------------------------------------------------- writing one object


def _r(x, nd=9):
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_r(v, nd) for v in x]
    return float(f"{float(x):.{nd}g}")


def write_object(
    tm,
    out_dir: Path,
    *,
    name: str,
    family: str,
    ycb_name: str,
    scale_class: str,
    split: str,
    canonical: bool,
    mass_kg: float,
    friction: float,
    rgba: Sequence[float],
    coacd_settings: dict,
    pieces=None,
    precut: dict | None = None,
    preview: bool = False,
    extra_meta: dict | None = None,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Run the pipeline on a watertight mesh (metres) and write the object folder; return its meta dict.

    ``pieces``: optional pre-cut parts of ``tm`` (same frame) for the convex decomposition.
    """
    check_solid(tm, name)
    lo, hi = tm.bounds
    offset = -(lo + hi) / 2.0
    tm = centre_on_bbox(tm)
    tm = limit_faces(tm)
    check_solid(tm, name)
    if pieces:
        pieces = [p.copy() for p in pieces]
        for p in pieces:
            p.apply_translation(offset)
    props = mass_properties(tm, mass_kg)
    t0 = time.perf_counter()
    hv, hf, hvol = convex_hull(tm.vertices)
    if preview or (not pieces and hvol <= SINGLE_HULL_RATIO * props["volume_m3"]):
        hv, hf, _ = convex_hull(decimate_hull(hv, SINGLE_HULL_MAX_VERTICES))
        hulls, report = [(hv, hf)], {"pieces": 1, "direct_hulls": 1, "coacd_calls": 0, "fallbacks": []}
    else:
        with np.errstate(all="ignore"):  # trimesh divides by zero on sliver pieces (they are skipped)
            hulls, report = convex_decomposition(tm, coacd_settings, pieces=pieces)
    t_coacd = time.perf_counter() - t0
    col_vol = hulls_union_volume(hulls)
    import trimesh

    support = trimesh.Trimesh(np.vstack([v for v, _ in hulls]), process=False).convex_hull
    classes = pose_candidates(support, props["com_m"])
    out_dir = Path(out_dir)
    tmp = out_dir.with_name(out_dir.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    header = f"sbgrasp object {name} (metres, object frame = bbox centre)"
    (tmp / "visual.obj").write_text(obj_text(tm.vertices, tm.faces, header, OBJ_DIGITS))
    (tmp / "collision.obj").write_text(
        compound_obj_text(hulls, f"{header}\nCoACD convex decomposition: {len(hulls)} hulls", OBJ_DIGITS)
    )
    (tmp / "model.urdf").write_text(
        urdf_text(name, mass_kg, props["com_m"], props["inertia_kg_m2"], rgba=rgba, lateral_friction=friction)
    )
    cands = [k for k in classes if k["p"] >= STABLE_POSE_SETTINGS["min_probability"]][: 2 * STABLE_POSE_SETTINGS["max_poses"]]
    cands = cands or classes[:1]
    held = check_poses_in_sim(tmp / "model.urdf", cands)
    n_rejected = held.count(False)
    poses = finalize_poses([k for k, h in zip(cands, held) if h] or cands[:1])
    meta = {
        "name": name,
        "family": family,
        "ycb_name": ycb_name,
        "scale_class": scale_class,
        "split": split,
        "canonical": bool(canonical),
        "bbox_m": _r(tm.extents, 7),
        "mass_kg": _r(mass_kg),
        "volume_m3": _r(props["volume_m3"]),
        "friction": float(friction),
        "urdf": "model.urdf",
        "visual_mesh": "visual.obj",
        "collision_mesh": "collision.obj",
        "stable_poses": poses,
        "stable_poses_rejected_in_sim": n_rejected,
        "com_m": _r(props["com_m"]),
        "inertia_kg_m2": _r(props["inertia_kg_m2"]),
        "density_kg_m3": _r(props["density_kg_m3"], 6),
        "collision": {
            "method": ("convex hull (mesh is convex)" if not pieces and report["coacd_calls"] == 0
                       else "pre-cut + hull/bisection" if pieces else "coacd"),
            "precut": precut or None,
            "report": report,
            "n_hulls": len(hulls),
            "volume_m3": _r(col_vol),
            "volume_ratio": round(col_vol / props["volume_m3"], 4),
            "settings": dict(coacd_settings),
        },
        "n_faces_visual": int(len(tm.faces)),
        "rgba": [float(x) for x in rgba],
    }
    if extra_meta:
        meta.update(extra_meta)
    (tmp / META_FILE).write_text(json.dumps(meta, indent=1) + "\n")
    if out_dir.exists():
        shutil.rmtree(out_dir)
    tmp.rename(out_dir)
    if log:
        log(f"{name}: {len(tm.faces)} faces, {len(hulls)} hulls (coacd {t_coacd:.1f}s), "
            f"collision/mesh volume {col_vol / props['volume_m3']:.3f}")
    return meta


# --------------------------------------------------------------------------- building the library


def family_mesh(family, variant: int, seed: int = SEED):
    """Watertight trimesh (metres, not yet centred) of one family variant, and its parameters."""
    params = family.params(variant, seed)
    tm = manifold_to_trimesh(family.make(params), 0.001)
    return tm, params


def build_one(spec: ObjectSpec, out_root: Path, seed: int = SEED, preview: bool = False) -> dict:
    """Build one object; returns a manifest record (with timing).

    ``preview``: single convex hull as collision (fast; for looking at shapes, never shipped).
    """
    from sbgrasp.assets.families import FAMILY_BY_NAME, GENERATOR_VERSION

    t0 = time.perf_counter()
    fam = FAMILY_BY_NAME[spec.family]
    params = fam.params(spec.variant, seed)
    solid, plan = fam.make_with_precut(params)
    tm = manifold_to_trimesh(solid, 0.001)
    if spec.variant == 0:
        mass = fam.mass_g / 1000.0
    else:  # variants keep the canonical object's density
        can, _ = family_mesh(fam, 0, seed)
        mass = fam.mass_g / 1000.0 * float(tm.volume) / float(can.volume)
    settings = dict(COACD_SETTINGS, **fam.coacd)
    pieces = None
    plan = plan or dict(fam.precut)
    if plan and not preview:
        pieces = [manifold_to_trimesh(q, 0.001) for q in precut_pieces(solid, plan)]
        plan = {k: ([round(z / 1000.0, 6) for z in v] if k == "z_mm" else (round(v / 1000.0, 6) if k == "grid_mm" else v))
                for k, v in plan.items()}
        plan = {k.replace("_mm", "_m"): v for k, v in plan.items()}
    meta = write_object(
        tm, Path(out_root) / spec.name, pieces=pieces, precut=plan or None,
        name=spec.name, family=fam.name, ycb_name=fam.ycb_name, scale_class=fam.scale_class,
        split=spec.split, canonical=spec.canonical, mass_kg=mass, friction=fam.friction, rgba=fam.rgba,
        coacd_settings=settings, preview=preview,
        extra_meta={"variant": spec.variant, "params": {k: (round(v, 6) if isinstance(v, float) else v) for k, v in sorted(params.items())},
                    "generator_version": GENERATOR_VERSION, "seed": seed},
    )
    dt = time.perf_counter() - t0
    return {
        "name": spec.name, "family": spec.family, "split": spec.split, "scale_class": fam.scale_class,
        "canonical": spec.canonical, "build_time_s": round(dt, 2), "n_hulls": meta["collision"]["n_hulls"],
        "collision_volume_ratio": meta["collision"]["volume_ratio"],
    }


def _build_one_star(args):
    spec, root, seed, preview = args
    return build_one(spec, Path(root), seed, preview)


def manifest_header(seed: int = SEED) -> dict:
    """The build settings the manifest records (before the build run and the object list)."""
    from sbgrasp.assets.families import GENERATOR_VERSION

    return {
        "generator_version": GENERATOR_VERSION,
        "seed": seed,
        "n_variants": N_VARIANTS,
        "novel_fraction": NOVEL_FRACTION,
        "novel_families": novel_families(seed),
        "units": "metres; object frame origin at the mesh bounding-box centre",
        "build_settings": {
            "coacd": COACD_SETTINGS,
            "single_hull_ratio": SINGLE_HULL_RATIO,
            "precut": {"piece_direct_ratio": PIECE_DIRECT_RATIO, "piece_bisect_ratio": PIECE_BISECT_RATIO,
                       "families": _family_precuts()},
            "coacd_family_overrides": _family_overrides(),
            "stable_poses": STABLE_POSE_SETTINGS,
            "obj_digits": OBJ_DIGITS,
            "visual_max_faces": VISUAL_MAX_FACES,
            "variant_mass_rule": "canonical object gets the YCB mass; variants keep the canonical density",
        },
    }


def _family_precuts() -> dict:
    from sbgrasp.assets.families import FAMILIES

    out = {}
    for f in FAMILIES:
        plan = f.make_with_precut(f.params(0, SEED))[1] or f.precut
        if plan:
            out[f.name] = plan
    return out


def _family_overrides() -> dict:
    from sbgrasp.assets.families import FAMILIES

    return {f.name: f.coacd for f in FAMILIES if f.coacd}


def _versions() -> dict:
    out = {"python": sys.version.split()[0]}
    for mod in ("trimesh", "manifold3d", "coacd", "numpy"):
        try:
            from importlib.metadata import version

            out[mod] = version(mod)
        except Exception:
            pass
    return out


def build_library(
    only: Iterable[str] | None = None,
    jobs: int = 1,
    out_root: Path | None = None,
    seed: int = SEED,
    log: Callable[[str], None] = print,
    preview: bool = False,
) -> dict:
    """Build (or, with ``only``, partially rebuild) the library; returns the manifest.

    ``only``: object names or shell-style patterns (``"mug*"`` is the mug and its variants).
    """
    from sbgrasp.catalogue import clear_cache
    from sbgrasp.paths import objects_dir

    root = Path(out_root) if out_root is not None else objects_dir()
    root.mkdir(parents=True, exist_ok=True)
    specs = object_specs(seed)
    by_name = {s.name: s for s in specs}
    if only:
        import fnmatch

        only = list(only)
        unknown = [n for n in only if not fnmatch.filter(list(by_name), n)]
        if unknown:
            import difflib

            hints = {n: difflib.get_close_matches(n, list(by_name), 3) for n in unknown}
            raise KeyError(f"unknown object(s) {unknown}; close matches: {hints}")
        todo = [s for s in specs if any(fnmatch.fnmatchcase(s.name, pat) for pat in only)]
    else:
        todo = specs
    old_records: dict[str, dict] = {}
    mpath = root / MANIFEST_FILE
    if mpath.is_file():
        try:
            old = json.loads(mpath.read_text())
            old_records = {o["name"]: {k: v for k, v in o.items() if k != "files"} for o in old.get("objects", [])}
            prev_info = old.get("build", {})
        except (ValueError, KeyError):
            prev_info = {}
    else:
        prev_info = {}
    log(f"building {len(todo)} object(s) into {root} with {jobs} job(s)")
    t0 = time.perf_counter()
    records = dict(old_records)
    failures = {}
    args = [(s, str(root), seed, preview) for s in todo]
    if jobs <= 1:
        for i, a in enumerate(args):
            try:
                rec = _build_one_star(a)
            except Exception as exc:  # keep going; report at the end
                failures[a[0].name] = repr(exc)
                log(f"[{i + 1}/{len(args)}] {a[0].name}: FAILED {exc!r}")
                continue
            records[rec["name"]] = rec
            log(f"[{i + 1}/{len(args)}] {rec['name']:28s} {rec['build_time_s']:6.2f}s  hulls={rec['n_hulls']:2d}  "
                f"vol_ratio={rec['collision_volume_ratio']:.3f}")
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(_build_one_star, a): a[0].name for a in args}
            for i, fut in enumerate(as_completed(futs)):
                name = futs[fut]
                try:
                    rec = fut.result()
                except Exception as exc:
                    failures[name] = repr(exc)
                    log(f"[{i + 1}/{len(args)}] {name}: FAILED {exc!r}")
                    continue
                records[rec["name"]] = rec
                log(f"[{i + 1}/{len(args)}] {rec['name']:28s} {rec['build_time_s']:6.2f}s  hulls={rec['n_hulls']:2d}  "
                    f"vol_ratio={rec['collision_volume_ratio']:.3f}")
    total = time.perf_counter() - t0
    if not only:
        # drop folders of objects that are no longer generated
        valid = set(by_name)
        for meta in root.glob(f"*/{META_FILE}"):
            if meta.parent.name not in valid:
                shutil.rmtree(meta.parent)
                records.pop(meta.parent.name, None)
    records = {n: r for n, r in records.items() if n in by_name}
    info = {
        "total_time_s": round(total, 1) if not only else prev_info.get("total_time_s"),
        "sum_object_time_s": round(sum(r.get("build_time_s", 0.0) for r in records.values()), 1),
        "jobs": jobs if not only else prev_info.get("jobs", jobs),
        "last_run": {"objects": len(todo), "time_s": round(total, 1), "jobs": jobs, "partial": bool(only),
                     "failures": failures},
        "versions": _versions(),
    }
    entries = [records.get(s.name, {"name": s.name, "family": s.family, "split": s.split}) for s in specs]
    manifest = write_manifest(root, entries, manifest_header(seed), info)
    clear_cache()
    log(f"built {len(todo) - len(failures)}/{len(todo)} object(s) in {total:.1f}s; "
        f"library: {manifest['n_objects']} objects, {manifest['library_bytes'] / 1e6:.1f} MB")
    if failures:
        raise RuntimeError(f"{len(failures)} object(s) failed: {failures}")
    return manifest

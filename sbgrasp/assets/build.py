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

Heavy libraries (trimesh, open3d, coacd, manifold3d) are imported inside the
functions; ``open3d`` is always imported before ``coacd`` (the other order
crashes with ``std::bad_cast``).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from sbgrasp.assets.catalogue import MANIFEST_FILE, META_FILE
from sbgrasp.assets.urdf import compound_obj_text, obj_text, urdf_text

SEED = 2022
N_VARIANTS = 2
NOVEL_FRACTION = 0.22
OBJ_DIGITS = 5  # 10 micrometre resolution in the OBJ files
VISUAL_MAX_FACES = 5000

#: CoACD settings chosen for speed (a whole-library build must fit ~15 min on one core).
COACD_SETTINGS: dict = {
    "threshold": 0.05,
    "max_convex_hull": 24,
    "preprocess_mode": "auto",  # procedural meshes are manifold: no remeshing, thin parts stay thin
    "preprocess_resolution": 40,
    "resolution": 1000,
    "mcts_nodes": 15,
    "mcts_iterations": 60,
    "mcts_max_depth": 2,
    "pca": False,
    "merge": True,
    "decimate": True,
    "max_ch_vertex": 96,
    "seed": 0,
}

STABLE_POSE_SETTINGS: dict = {
    "max_poses": 5,
    "min_distinct": 3,
    "min_probability": 0.01,
    "merge_angle_deg": 15.0,
    "support": "convex hull of the collision hulls",
    "sim_check": "each pose held 0.5 s in PyBullet (default PhysicsConfig), kept if it tilts < 5 deg",
}
POSE_CHECK_S = 0.5
POSE_CHECK_TILT_DEG = 5.0

#: a mesh whose convex hull is this close to its volume gets its hull as the single collision part
SINGLE_HULL_RATIO = 1.025
SINGLE_HULL_MAX_VERTICES = 160
#: a pre-cut piece whose hull is within this ratio of its volume is taken as one hull ...
PIECE_DIRECT_RATIO = 1.3
#: ... otherwise it is bisected until every part's hull is within this ratio
PIECE_BISECT_RATIO = 1.2

FILES = ("visual.obj", "collision.obj", "model.urdf", META_FILE)


class MeshError(ValueError):
    """A mesh that the pipeline cannot turn into a simulation object."""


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


# --------------------------------------------------------------------------- mesh helpers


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
    import open3d as o3d
    import trimesh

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


# --------------------------------------------------------------------------- convex decomposition


class CoacdCrash(RuntimeError):
    """CoACD aborted (it can kill its process on some meshes) or timed out."""


def _coacd():
    import open3d  # noqa: F401  (must precede coacd: the other order crashes with std::bad_cast)
    import coacd

    try:
        coacd.set_log_level("error")
    except Exception:  # pragma: no cover - older coacd
        pass
    return coacd


def _coacd_stdio_server() -> None:  # runs in a child process: `python -c ...`
    """Serve CoACD requests (pickled over stdin / a private copy of stdout).

    fd 1 is pointed at stderr so CoACD's C++ logging cannot corrupt the result stream.
    """
    import pickle

    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    coacd = _coacd()
    inp = sys.stdin.buffer
    while True:
        try:
            msg = pickle.load(inp)
        except EOFError:
            return
        if msg is None:
            return
        v, f, kw = msg
        try:
            parts = coacd.run_coacd(coacd.Mesh(v, f), **kw)
            res = ("ok", [(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.int64)) for a, b in parts])
        except Exception as exc:  # a Python-level error (C++ aborts kill the process instead)
            res = ("error", repr(exc))
        pickle.dump(res, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()


class _CoacdWorker:
    """A child process running CoACD, restarted after a crash, so an abort cannot take the caller down."""

    def __init__(self):
        self.proc = None

    def _start(self):
        import subprocess

        pkg_parent = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = pkg_parent + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env.setdefault("OMP_NUM_THREADS", "1")
        self.proc = subprocess.Popen(
            [sys.executable, "-c", "from sbgrasp.assets.build import _coacd_stdio_server as s; s()"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env,
        )

    def stop(self):
        proc, self.proc = self.proc, None
        if proc is None:
            return
        try:
            proc.stdin.close()
        except Exception:
            pass
        try:
            proc.wait(timeout=5)
        except Exception:
            proc.kill()
            proc.wait()
        for fh in (proc.stdout,):
            try:
                fh.close()
            except Exception:
                pass

    def run(self, v, f, kw, timeout_s: float = 900.0):
        import pickle
        import select

        if self.proc is None or self.proc.poll() is not None:
            self.stop()
            self._start()
        proc = self.proc
        try:
            pickle.dump((v, f, kw), proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            proc.stdin.flush()
            ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
            if not ready:
                proc.kill()
                self.stop()
                raise CoacdCrash(f"CoACD timed out after {timeout_s:.0f}s")
            status, payload = pickle.load(proc.stdout)
        except (EOFError, BrokenPipeError, pickle.UnpicklingError, OSError):
            try:
                code = proc.wait(timeout=5)
            except Exception:
                code = None
            self.stop()
            raise CoacdCrash(f"CoACD aborted (exit code {code})") from None
        if status != "ok":
            raise CoacdCrash(f"CoACD failed: {payload}")
        return payload


_WORKER: _CoacdWorker | None = None


def run_coacd(tm, settings: dict, isolated: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
    """Raw CoACD parts of ``tm``; ``isolated`` runs it in a child process (crash-safe)."""
    global _WORKER
    v = np.ascontiguousarray(tm.vertices, dtype=np.float64)
    f = np.ascontiguousarray(tm.faces, dtype=np.int64)
    if not isolated:
        coacd = _coacd()
        return [(np.asarray(a), np.asarray(b)) for a, b in coacd.run_coacd(coacd.Mesh(v, f), **settings)]
    if _WORKER is None:
        import atexit

        _WORKER = _CoacdWorker()
        atexit.register(_WORKER.stop)
    return _WORKER.run(v, f, dict(settings))


def _hull(vertices):
    import trimesh

    h = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), process=False).convex_hull
    return np.asarray(h.vertices), np.asarray(h.faces), float(h.volume)


def _decimate_hull(v: np.ndarray, max_vertices: int) -> np.ndarray:
    """Keep at most ``max_vertices`` hull vertices (farthest-point sampling; deterministic)."""
    if len(v) <= max_vertices:
        return v
    c = v.mean(axis=0)
    idx = [int(np.argmax(np.linalg.norm(v - c, axis=1)))]
    d = np.linalg.norm(v - v[idx[0]], axis=1)
    for _ in range(max_vertices - 1):
        i = int(np.argmax(d))
        idx.append(i)
        d = np.minimum(d, np.linalg.norm(v - v[i], axis=1))
    return v[sorted(idx)]


def bisect_hulls(tm, max_ratio: float = 1.08, depth: int = 5, max_vertices: int = 64):
    """Fallback decomposition: split along the longest axis until each piece's hull is tight."""
    out = []
    stack = [(trimesh_to_manifold(tm), 0)]
    while stack:
        piece, d = stack.pop()
        vol = piece.volume()
        if piece.is_empty() or vol <= 0:
            continue
        pts = np.asarray(piece.to_mesh().vert_properties, dtype=np.float64)[:, :3]
        hv, hf, hvol = _hull(pts)
        if d >= depth or hvol <= max_ratio * vol:
            hv, hf, _ = _hull(_decimate_hull(hv, max_vertices))
            out.append((hv, hf))
            continue
        b = piece.bounding_box()
        lo, hi = np.asarray(b[:3]), np.asarray(b[3:])
        ax = int(np.argmax(hi - lo))
        n = [0.0, 0.0, 0.0]
        n[ax] = 1.0
        above, below = piece.split_by_plane(n, float((lo[ax] + hi[ax]) / 2))
        for part in (above, below):
            for q in part.decompose():
                stack.append((q, d + 1))
    return out


def convex_decomposition(tm, settings: dict, pieces=None, direct_ratio: float = PIECE_DIRECT_RATIO) -> tuple[list, dict]:
    """Convex hulls approximating ``tm``, sorted deterministically, and a report.

    Without ``pieces``: CoACD on the whole mesh (in a child process; if it
    aborts it is retried with another seed, then :func:`bisect_hulls` is used).
    With ``pieces`` (pre-cut parts of ``tm``, same frame): a piece whose
    convex hull is within ``direct_ratio`` of its volume is its own hull; the
    others are split by :func:`bisect_hulls` (deterministic and fast; CoACD is
    slow and erratic on such small pieces).
    """
    kw = dict(settings)
    max_v = int(kw.get("max_ch_vertex", 256))
    hulls = []
    report = {"pieces": len(pieces) if pieces else 1, "direct_hulls": 0, "bisected_pieces": 0, "coacd_calls": 0,
              "fallbacks": []}
    if pieces:
        for piece in pieces:
            hv, hf, hvol = _hull(piece.vertices)
            if hvol <= direct_ratio * float(piece.volume):
                hv, hf, _ = _hull(_decimate_hull(hv, max_v))
                hulls.append((hv, hf))
                report["direct_hulls"] += 1
            else:
                hulls.extend(bisect_hulls(piece, max_ratio=PIECE_BISECT_RATIO, depth=4, max_vertices=max_v))
                report["bisected_pieces"] += 1
    else:
        parts = None
        for attempt in range(2):
            try:
                report["coacd_calls"] += 1
                parts = run_coacd(tm, dict(kw, seed=int(kw.get("seed", 0)) + attempt))
                break
            except CoacdCrash as exc:
                report["fallbacks"].append(f"attempt {attempt}: {exc}")
        if parts is None:
            report["fallbacks"].append("bisection fallback")
            hulls.extend(bisect_hulls(tm, max_vertices=max_v))
        else:
            for v, _f in parts:
                if len(v) < 4:
                    continue
                try:
                    hv, hf, hvol = _hull(v)
                except Exception:
                    continue
                if hvol > 0:
                    hulls.append((hv, hf))
    if not hulls:
        raise MeshError("convex decomposition returned no usable hull")
    hulls.sort(key=lambda vf: tuple(np.round(vf[0].mean(axis=0), 6)) + (len(vf[0]),))
    return hulls, report


def hulls_union_volume(hulls) -> float:
    import manifold3d as mf

    ms = [mf.Manifold.hull_points(np.asarray(v, dtype=np.float64)) for v, _ in hulls]
    return float(mf.Manifold.batch_boolean(ms, mf.OpType.Add).volume())


def _hull_ratio(q) -> float:
    import manifold3d as mf

    pts = np.asarray(q.to_mesh().vert_properties, dtype=np.float64)[:, :3]
    return mf.Manifold.hull_points(pts).volume() / max(q.volume(), 1e-12)


def _merge_runs(pieces, merge_ratio: float):
    """Merge consecutive pieces while the merged piece is connected and its hull stays tight."""
    out, run = [], None
    for piece in pieces:
        if run is not None:
            merged = run + piece
            if len(merged.decompose()) == 1 and _hull_ratio(merged) <= merge_ratio:
                run = merged
                continue
            out.extend(q for q in run.decompose() if q.volume() > 1e-9)
        run = piece
    if run is not None:
        out.extend(q for q in run.decompose() if q.volume() > 1e-9)
    return out


def sector_pieces(m, sectors: int, z_levels=(), merge_ratio: float = 1.03):
    """Cut a manifold (axis of revolution = z through the origin) into angular sectors and z bands.

    Within each band, neighbouring sectors are merged while the convex hull
    of the merged piece stays within ``merge_ratio`` of its volume (a flat
    floor becomes one piece; a curved wall stays one piece per sector).
    """
    import manifold3d as mf

    from sbgrasp.assets.families import poly

    bb = m.bounding_box()
    rbig = 10.0 * max(abs(x) for x in bb) + 1.0
    zs = [bb[2] - 1.0] + sorted(z_levels) + [bb[5] + 1.0]
    out = []
    for z0, z1 in zip(zs[:-1], zs[1:]):
        band = m ^ mf.Manifold.cube([2 * rbig, 2 * rbig, z1 - z0]).translate([-rbig, -rbig, z0])
        if band.is_empty():
            continue
        row = []
        for k in range(sectors):
            a0, a1 = 2 * np.pi * k / sectors, 2 * np.pi * (k + 1) / sectors
            pts = [(0.0, 0.0)] + [(rbig * np.cos(a), rbig * np.sin(a)) for a in np.linspace(a0, a1, 4)]
            piece = band ^ poly(pts).extrude(z1 - z0 + 2.0).translate([0, 0, z0 - 1.0])
            if not piece.is_empty() and piece.volume() > 1e-9:
                row.append(piece)
        out.extend(_merge_runs(row, merge_ratio))
    return out


def grid_pieces(m, cell: float, merge_ratio: float = 1.05):
    """Cut a manifold by a grid of axis-aligned planes about ``cell`` apart (thin plates, rings, slots).

    Consecutive cells along the last cut axis are merged back while their hull stays tight.
    """
    bb = m.bounding_box()
    pieces = [m]
    for ax in range(3):
        ext = bb[ax + 3] - bb[ax]
        k = int(round(ext / cell))
        if k < 2:
            continue
        cuts = np.linspace(bb[ax], bb[ax + 3], k + 1)[1:-1]
        n = [0.0, 0.0, 0.0]
        n[ax] = 1.0
        new = []
        for p in pieces:
            rest = p
            for c in cuts:
                upper, lower = rest.split_by_plane(n, float(c))
                new.extend(q for q in lower.decompose() if q.volume() > 1e-9)
                rest = upper
                if rest.is_empty():
                    break
            new.extend(q for q in rest.decompose() if q.volume() > 1e-9)
        pieces = new
    return _merge_runs(pieces, merge_ratio)


def precut_pieces(m, plan: dict):
    """Pieces of ``m`` (mm) for a pre-cut plan: ``sectors`` (+ ``z_mm``) or ``grid_mm``."""
    if "sectors" in plan:
        return sector_pieces(m, int(plan["sectors"]), plan.get("z_mm", ()))
    if "grid_mm" in plan:
        return grid_pieces(m, float(plan["grid_mm"]))
    raise ValueError(f"unknown pre-cut plan {plan}")


# --------------------------------------------------------------------------- stable poses


def _quat_xyzw(R: np.ndarray) -> list[float]:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()
    if q[3] < 0:
        q = -q
    return [float(x) for x in q]


def pose_candidates(support, com: np.ndarray, settings: dict | None = None) -> list[dict]:
    """Resting-pose classes of a solid whose contact geometry is ``support`` (most probable first).

    ``support``: mesh whose convex hull touches the plane (the collision
    hulls' vertices, so the poses are those of the simulated body). trimesh's
    quasi-static estimate gives one pose per hull face; poses are merged
    into classes when their up-direction (object frame) is within
    ``merge_angle_deg`` or when they share height and probability (a symmetry
    class, e.g. the side faces of a cylinder or the faces of a sphere).
    Returns dicts with ``R`` (object -> world rotation), ``z``, ``p``.
    """
    import trimesh

    s = dict(STABLE_POSE_SETTINGS, **(settings or {}))
    with np.errstate(all="ignore"):
        transforms, probs = trimesh.poses.compute_stable_poses(support, center_mass=np.asarray(com))
    verts = np.asarray(support.convex_hull.vertices)
    cands = []
    for T, p in zip(transforms, probs):
        R = np.asarray(T)[:3, :3]
        z = float(-np.min((verts @ R.T)[:, 2]))
        up_obj = R.T @ np.array([0.0, 0.0, 1.0])
        cands.append({"R": R, "z": z, "p": float(p), "up": up_obj})
    cands.sort(key=lambda c: -c["p"])
    cos_t = np.cos(np.radians(s["merge_angle_deg"]))
    classes: list[dict] = []
    for c in cands:
        for k in classes:
            same_up = float(np.dot(k["up"], c["up"])) > cos_t
            same_sym = abs(k["z"] - c["z"]) < 5e-4 and abs(k["p0"] - c["p"]) <= 0.03 * max(k["p0"], c["p"]) + 1e-6
            if same_up or same_sym:
                k["p"] += c["p"]
                break
        else:
            classes.append(dict(c, p0=c["p"]))
    total = sum(k["p"] for k in classes) or 1.0
    for k in classes:
        k["p"] /= total
    classes.sort(key=lambda k: -k["p"])
    return classes


def finalize_poses(classes: list[dict], settings: dict | None = None) -> list[dict]:
    """Keep the most probable (>= ``min_probability``) classes; pad with yaw copies up to ``min_distinct``.

    Padding happens only when the object genuinely has fewer distinct poses
    (a ball, a bowl): yaw-rotated copies of the most probable pose share its
    probability.
    """
    s = dict(STABLE_POSE_SETTINGS, **(settings or {}))
    keep = [k for k in classes if k["p"] >= s["min_probability"]] or classes[:1]
    keep = keep[: s["max_poses"]]
    out = [{"quat_xyzw": _quat_xyzw(k["R"]), "z_m": k["z"], "probability": k["p"]} for k in keep]
    if len(out) < s["min_distinct"] and out:
        base = keep[0]
        n_copies = s["min_distinct"] - len(out) + 1
        share = base["p"] / n_copies
        out[0]["probability"] = share
        for i in range(1, n_copies):
            a = 2 * np.pi * i / n_copies
            Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            out.append({"quat_xyzw": _quat_xyzw(Rz @ base["R"]), "z_m": base["z"], "probability": share, "yaw_copy": True})
        out.sort(key=lambda d: -d["probability"])
    for d in out:
        d["quat_xyzw"] = [round(x, 8) for x in d["quat_xyzw"]]
        d["z_m"] = round(d["z_m"], 7)
        d["probability"] = round(d["probability"], 6)
    return out


def stable_poses(support, com: np.ndarray, settings: dict | None = None) -> list[dict]:
    """Distinct resting poses (no physics check): :func:`pose_candidates` + :func:`finalize_poses`."""
    return finalize_poses(pose_candidates(support, com, settings), settings)


def _link_pose(pb, body):
    """URDF link-frame pose (PyBullet's base pose is the inertial frame)."""
    pos, orn = pb.getBasePositionAndOrientation(body)
    dyn = pb.getDynamicsInfo(body, -1)
    ip, io = pb.invertTransform(dyn[3], dyn[4])
    return pb.multiplyTransforms(pos, orn, ip, io)


class _quiet_stdout:
    """Silence C-level stdout (fd 1) inside the block."""

    def __enter__(self):
        try:
            sys.stdout.flush()
            self.saved = os.dup(1)
            self.null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(self.null, 1)
        except OSError:
            self.saved = None
        return self

    def __exit__(self, *exc):
        if self.saved is not None:
            os.dup2(self.saved, 1)
            os.close(self.saved)
            os.close(self.null)


def check_poses_in_sim(urdf_path: Path, classes: list[dict], hold_s: float = POSE_CHECK_S,
                       max_tilt_deg: float = POSE_CHECK_TILT_DEG) -> list[bool]:
    """For each pose class: placed 0.5 mm above a plane, does the body stay (tilt < ``max_tilt_deg``)?"""
    from sbgrasp.sim.world import World

    ok = []
    with _quiet_stdout():  # PyBullet prints its build banner on connect
        world = World()
    with world:
        pb = world.pb
        for k in classes:
            world.reset()
            plane = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_PLANE), -1, [0, 0, 0])
            pb.changeDynamics(plane, -1, lateralFriction=world.physics.default_lateral_friction)
            q = _quat_xyzw(k["R"])
            body = world.load_urdf(urdf_path, (0, 0, k["z"] + 5e-4), q, flags=pb.URDF_USE_INERTIA_FROM_FILE)
            world.step(world.steps_for(hold_s))
            _, q1 = _link_pose(pb, body)
            d = abs(float(np.dot(np.asarray(q1), np.asarray(q))))
            ok.append(2.0 * np.degrees(np.arccos(min(1.0, d))) < max_tilt_deg)
    return ok


# --------------------------------------------------------------------------- writing one object


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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
    hv, hf, hvol = _hull(tm.vertices)
    if preview or (not pieces and hvol <= SINGLE_HULL_RATIO * props["volume_m3"]):
        hv, hf, _ = _hull(_decimate_hull(hv, SINGLE_HULL_MAX_VERTICES))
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


def file_checksums(folder: Path) -> dict:
    return {f: sha256_file(folder / f) for f in FILES if (folder / f).is_file()}


def write_manifest(root: Path, records: dict[str, dict], specs: list[ObjectSpec], seed: int, info: dict) -> dict:
    from sbgrasp.assets.families import GENERATOR_VERSION

    objects = []
    for spec in specs:
        folder = root / spec.name
        if not (folder / META_FILE).is_file():
            continue
        rec = dict(records.get(spec.name, {"name": spec.name, "family": spec.family, "split": spec.split}))
        rec["files"] = file_checksums(folder)
        objects.append(rec)
    total_bytes = sum((root / o["name"] / f).stat().st_size for o in objects for f in o["files"])
    manifest = {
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
        "build": info,
        "n_objects": len(objects),
        "library_bytes": total_bytes,
        "objects": objects,
    }
    (root / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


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
    from sbgrasp.assets.catalogue import clear_cache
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
    manifest = write_manifest(root, records, specs, seed, info)
    clear_cache()
    log(f"built {len(todo) - len(failures)}/{len(todo)} object(s) in {total:.1f}s; "
        f"library: {manifest['n_objects']} objects, {manifest['library_bytes'] / 1e6:.1f} MB")
    if failures:
        raise RuntimeError(f"{len(failures)} object(s) failed: {failures}")
    return manifest


def verify_manifest(root: Path | None = None) -> list[str]:
    """Problems found (checksum mismatch, missing file); empty list when the library matches its manifest."""
    from sbgrasp.paths import objects_dir

    root = Path(root) if root is not None else objects_dir()
    manifest = json.loads((root / MANIFEST_FILE).read_text())
    problems = []
    for o in manifest["objects"]:
        for f, sha in o["files"].items():
            p = root / o["name"] / f
            if not p.is_file():
                problems.append(f"missing {p}")
            elif sha256_file(p) != sha:
                problems.append(f"checksum mismatch {p}")
    return problems

"""Dense per-object grasp labels (GraspNet-1Billion style), vectorised and cached.

For each object: ``num_points`` surface points (farthest-point sampled from a
dense seeded surface sample), and for each point the dense grid of
300 approach views x 12 in-plane angles x 4 depths (the grasp grid of GraspNet-1Billion,
Fang et al., CVPR 2020, and of its GraspNet-baseline code):

* the grasp frame of (point p, view v, angle k, depth d) has its origin at p and
  rotation ``rotation_from_approach(-views[v], k * pi / 12)`` (object frame);
* **jaw width**: the jaws start fully open (``max_width_m`` = 0.10 m) on the
  line through the fingertip point ``p + d * approach`` along the closing axis
  and close onto the surface (two ray casts, as dex-net's ``close_fingers``
  does in graspnetAPI's evaluation). The gripper is centred on p (GraspNet
  convention), so the label width is the opening that just reaches both
  contacts from that centre, ``2 max(|y_1|, |y_2|)`` with ``y_i`` the contacts'
  offsets along the closing axis; for a centred grasp that is the distance
  between the contacts (a box's side length). No contact on either side, or a
  jaw that starts inside the object (wider than 0.10 m there), means "no grasp";
* **friction**: the smallest mu in 0.1, 0.2, ..., 1.0 that passes the antipodal
  test at the two contacts (:mod:`sbgrasp.geometry.force_closure`), or none;
* **self-collision**: whether the box gripper (height 0.02, finger width 0.01,
  palm depth 0.02, fingers from x = -0.02 to x = depth), opened to the contact
  width plus ``jaw_clearance_m`` on each side (capped at 0.10 m), intersects the
  object itself (ray probes through the boxes, :func:`sbgrasp.geometry.collision.mesh_collisions`);
* **tolerance** (GraspNet-baseline's ``generate_tolerance_label.py``): the largest
  radius r in 0, 1, ..., 50 mm such that at least 80 % of the labelled points
  within r of p have a collision-free grasp with mu <= 0.55 at the same
  (view, angle, depth).

Storage (``.npz``, compressed): ``points`` (P, 3) float32 and ``normals``
(P, 3) float16 in the object frame; ``mu_code`` (P, V, A, D) uint8 (0 = no
force closure, k = mu 0.1 k); ``width`` (P, V, A, D) float16 metres (0 without
contacts); ``self_collision`` packed bits of (P, V, A, D); ``tolerance_mm``
(P, V, A, D) uint8; ``meta`` JSON (settings, mesh sha256, content hash, timing).

Caching: :func:`annotate_object` keys the file by a content hash of the mesh
file's bytes, the settings and :data:`ANNOTATION_VERSION`; a matching file is
loaded instead of recomputed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sbgrasp.assets.meshes import load_mesh
from sbgrasp.geometry.collision import GripperGeometry, mesh_collisions
from sbgrasp.geometry.force_closure import (
    LABEL_MU_GRID, MeshRaycaster, antipodal_min_mu, find_contacts, mu_code,
)
from sbgrasp.grasp import (DEPTH_BINS_M, JAW_CLEARANCE_M, MAX_WIDTH_M, NUM_ANGLES, NUM_VIEWS, generate_views,
                           rotation_from_approach)

#: bump when the labelling algorithm changes (invalidates every cache entry)
ANNOTATION_VERSION = "1"


@dataclass(frozen=True)
class AnnotationConfig:
    """Settings of the per-object labels (all saved in every label file and hashed into its key).

    num_points: labelled surface points per object (farthest-point sampled from
    ``candidate_points`` seeded surface samples); num_views / num_angles /
    depths_m: the grasp grid; max_width_m: widest jaw opening; jaw_clearance_m:
    extra opening per side for the self-collision check; tolerance_*:
    GraspNet-baseline's tolerance label (radii 0..max in steps, positive = mu <=
    tolerance_mu_thresh, ratio >= tolerance_pos_ratio); chunk_points: points
    labelled per vectorised batch (memory ~ 60 MB per point); nthreads: Open3D
    ray-casting threads (0 = auto).
    """

    num_points: int = 256
    candidate_points: int = 8000
    num_views: int = NUM_VIEWS
    num_angles: int = NUM_ANGLES
    depths_m: tuple = DEPTH_BINS_M
    max_width_m: float = MAX_WIDTH_M
    mu_grid: tuple = LABEL_MU_GRID
    jaw_clearance_m: float = JAW_CLEARANCE_M
    gripper: GripperGeometry = field(default_factory=GripperGeometry)
    tolerance: bool = True
    tolerance_max_m: float = 0.05
    tolerance_step_m: float = 0.001
    tolerance_mu_thresh: float = 0.55
    tolerance_pos_ratio: float = 0.8
    seed: int = 0
    chunk_points: int = 4
    nthreads: int = 1

    def __post_init__(self):
        object.__setattr__(self, "depths_m", tuple(float(d) for d in self.depths_m))
        object.__setattr__(self, "mu_grid", tuple(float(m) for m in self.mu_grid))
        if isinstance(self.gripper, dict):
            object.__setattr__(self, "gripper", GripperGeometry(**self.gripper))
        if self.num_points < 1 or self.candidate_points < self.num_points:
            raise ValueError("need 1 <= num_points <= candidate_points")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["depths_m"] = list(self.depths_m)
        d["mu_grid"] = list(self.mu_grid)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "AnnotationConfig":
        d = dict(d)
        d["depths_m"] = tuple(d["depths_m"])
        d["mu_grid"] = tuple(d["mu_grid"])
        d["gripper"] = GripperGeometry(**d["gripper"])
        return cls(**d)

    def label_dict(self) -> dict:
        """The settings that change the labels (hashed); chunking / threads do not."""
        d = self.to_dict()
        d.pop("chunk_points")
        d.pop("nthreads")
        return d

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return (self.num_points, self.num_views, self.num_angles, len(self.depths_m))

    @property
    def grasps_per_object(self) -> int:
        return int(np.prod(self.shape))


@dataclass
class ObjectLabels:
    """Labels of one object (object frame); see the module docstring for the arrays."""

    points: np.ndarray
    normals: np.ndarray
    mu_code: np.ndarray
    width: np.ndarray
    self_collision: np.ndarray
    tolerance_mm: np.ndarray
    meta: dict

    @property
    def config(self) -> AnnotationConfig:
        return AnnotationConfig.from_dict(self.meta["config"])

    @property
    def mu(self) -> np.ndarray:
        """(P, V, A, D) float32 minimal passing mu (0 = none), self-collisions *not* removed."""
        return decode_mu(self.mu_code, self.config.mu_grid)

    @property
    def valid(self) -> np.ndarray:
        """(P, V, A, D) bool: force closure within the mu grid, width <= max, no self-collision."""
        return (self.mu_code > 0) & ~self.self_collision

    def collision_free_mu(self) -> np.ndarray:
        """(P, V, A, D) float32 mu with self-colliding grasps set to 0 (the score source)."""
        return np.where(self.valid, self.mu, np.float32(0.0)).astype(np.float32)

    def open_width(self) -> np.ndarray:
        """(P, V, A, D) float64 jaw opening used for collision checks: width + 2 clearance, capped."""
        cfg = self.config
        return np.minimum(self.width.astype(np.float64) + 2 * cfg.jaw_clearance_m, cfg.max_width_m)

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(
            tmp,
            points=self.points.astype(np.float32),
            normals=self.normals.astype(np.float16),
            mu_code=self.mu_code.astype(np.uint8),
            width=self.width.astype(np.float16),
            self_collision=np.packbits(self.self_collision.reshape(-1)),
            tolerance_mm=self.tolerance_mm.astype(np.uint8),
            shape=np.asarray(self.mu_code.shape, dtype=np.int64),
            meta=np.frombuffer(json.dumps(self.meta).encode(), dtype=np.uint8),
        )
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | Path) -> "ObjectLabels":
        with np.load(path, allow_pickle=False) as z:
            shape = tuple(int(s) for s in z["shape"])
            n = int(np.prod(shape))
            return cls(
                points=z["points"].astype(np.float64),
                normals=z["normals"].astype(np.float64),
                mu_code=z["mu_code"],
                width=z["width"],
                self_collision=np.unpackbits(z["self_collision"], count=n).astype(bool).reshape(shape),
                tolerance_mm=z["tolerance_mm"],
                meta=json.loads(bytes(z["meta"]).decode()),
            )


def decode_mu(code: np.ndarray, grid=LABEL_MU_GRID) -> np.ndarray:
    """uint8 mu codes -> float32 mu (0 where code is 0)."""
    table = np.concatenate([[0.0], np.asarray(sorted(grid), dtype=np.float64)]).astype(np.float32)
    return table[np.asarray(code, dtype=np.int64)]


# ----------------------------------------------------------------------------- sampling


def farthest_point_sampling(points: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """Indices of ``n`` farthest-point-sampled rows of ``points`` (deterministic from ``start``)."""
    pts = np.asarray(points, dtype=np.float64)
    n = min(int(n), len(pts))
    idx = np.empty(n, dtype=np.int64)
    idx[0] = start
    d = np.linalg.norm(pts - pts[start], axis=1)
    for i in range(1, n):
        j = int(np.argmax(d))
        idx[i] = j
        d = np.minimum(d, np.linalg.norm(pts - pts[j], axis=1))
    return idx


def sample_surface_points(mesh, num_points: int, candidates: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(points (n, 3), outward normals (n, 3))``: FPS over ``candidates`` seeded area-uniform samples."""
    rng = np.random.default_rng(seed)
    areas = np.asarray(mesh.area_faces, dtype=np.float64)
    faces = rng.choice(len(areas), size=candidates, p=areas / areas.sum())
    tri = np.asarray(mesh.triangles, dtype=np.float64)[faces]
    r1, r2 = rng.random(candidates), rng.random(candidates)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    cand = np.einsum("nk,nkj->nj", bary, tri)
    normals = np.asarray(mesh.face_normals, dtype=np.float64)[faces]
    sel = farthest_point_sampling(cand, num_points, start=int(rng.integers(candidates)))
    return cand[sel], normals[sel]


def grasp_rotations(num_views: int = NUM_VIEWS, num_angles: int = NUM_ANGLES) -> np.ndarray:
    """(V, A, 3, 3) grasp rotations of the label grid: approach = -views[v], angle = k pi / A."""
    views = generate_views(num_views)
    angles = np.arange(num_angles) * np.pi / num_angles
    a = np.repeat(-views, num_angles, axis=0)
    t = np.tile(angles, num_views)
    return rotation_from_approach(a, t).reshape(num_views, num_angles, 3, 3)


# ----------------------------------------------------------------------------- labelling


def _label_points(rc: MeshRaycaster, pts: np.ndarray, R: np.ndarray, cfg: AnnotationConfig):
    """Labels of a batch of points: (mu_code, width, self_collision), each (c, V, A, D)."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    c = len(pts)
    V, A = R.shape[:2]
    D = len(cfg.depths_m)
    Rf = R.reshape(V * A, 3, 3)
    a, y = Rf[:, :, 0], Rf[:, :, 1]
    depths = np.asarray(cfg.depths_m)
    centres = pts[:, None, None, :] + depths[None, None, :, None] * a[None, :, None, :]  # (c, VA, D, 3)
    axes = np.broadcast_to(y[None, :, None, :], centres.shape)
    con = find_contacts(rc, centres.reshape(-1, 3), axes.reshape(-1, 3), cfg.max_width_m)
    # opening of a gripper centred on p that reaches both contacts: 2 max(|y1|, |y2|) = W - 2 min(t1, t2)
    t_min = np.minimum(con["t1"], con["t2"])
    width = np.where(con["found"], cfg.max_width_m - 2.0 * t_min, 0.0)
    ok = con["found"] & (con["contact_width"] > 0) & (width <= cfg.max_width_m + 1e-9)
    min_mu = antipodal_min_mu(con["c1"], con["n1"], con["c2"], con["n2"])
    code = np.where(ok, mu_code(min_mu, cfg.mu_grid), 0).astype(np.uint8)
    coll = np.zeros(len(code), dtype=bool)
    idx = np.flatnonzero(code > 0)
    if len(idx):
        va = (idx // D) % (V * A)
        pi = idx // (D * V * A)
        di = idx % D
        w_open = np.minimum(width[idx] + 2 * cfg.jaw_clearance_m, cfg.max_width_m)
        coll[idx] = mesh_collisions(rc, Rf[va], pts[pi], w_open, depths[di], cfg.gripper)
    shape = (c, V, A, D)
    return code.reshape(shape), width.astype(np.float32).reshape(shape), coll.reshape(shape)


def label_points(mesh, points: np.ndarray, config: AnnotationConfig | None = None):
    """Labels at chosen surface points (object frame): ``(mu_code, width, self_collision)``, each (n, V, A, D).

    ``mesh`` is a ``trimesh.Trimesh`` or a :class:`MeshRaycaster`. No tolerance, no caching.
    """
    cfg = config or AnnotationConfig()
    rc = mesh if isinstance(mesh, MeshRaycaster) else MeshRaycaster.from_trimesh(mesh, nthreads=cfg.nthreads)
    return _label_points(rc, points, grasp_rotations(cfg.num_views, cfg.num_angles), cfg)


def tolerance_labels(points: np.ndarray, positive: np.ndarray, max_m: float = 0.05, step_m: float = 0.001,
                     pos_ratio: float = 0.8) -> np.ndarray:
    """GraspNet-baseline tolerance (mm, uint8) from per-point positives (P, ...) -- see the module docstring.

    Same result as ``generate_tolerance_label.py`` (for each radius r = 0, step, ..., max: the
    grasps whose positive ratio over the points within r is >= pos_ratio get tolerance r; stop
    at the first radius where none does), computed per point over the distinct neighbour counts.
    """
    P = len(points)
    pos = positive.reshape(P, -1)
    G = pos.shape[1]
    dist = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    radii = np.arange(0.0, max_m + 1e-9, step_m)
    tol = np.zeros((P, G), dtype=np.float32)
    any_pos = pos.any(axis=1)
    for i in range(P):
        if not any_pos[i]:
            continue  # at r = 0 the ball is the point itself: nothing positive, stop
        order = np.argsort(dist[i], kind="stable")
        counts = np.searchsorted(dist[i][order], radii + 1e-12, side="right")   # points within each radius
        sums = np.zeros(G, dtype=np.float32)
        done = 0
        k = 0
        while k < len(radii):
            c = int(counts[k])
            last = k
            while last + 1 < len(radii) and counts[last + 1] == c:
                last += 1                                   # radii k..last see the same ball
            if c > done:
                sums += pos[order[done:c]].sum(axis=0, dtype=np.float32)
                done = c
            mask = sums >= pos_ratio * c - 1e-6
            if not mask.any():
                break
            tol[i, mask] = radii[last]
            k = last + 1
    return np.round(tol * 1000).astype(np.uint8).reshape(positive.shape)


def annotate_mesh(mesh, config: AnnotationConfig | None = None, progress: bool = False) -> ObjectLabels:
    """Label a watertight ``trimesh.Trimesh`` (metres, object frame). No caching."""
    cfg = config or AnnotationConfig()
    t0 = time.perf_counter()
    pts, normals = sample_surface_points(mesh, cfg.num_points, cfg.candidate_points, cfg.seed)
    P = len(pts)
    rc = MeshRaycaster.from_trimesh(mesh, nthreads=cfg.nthreads)
    R = grasp_rotations(cfg.num_views, cfg.num_angles)
    shape = (P, cfg.num_views, cfg.num_angles, len(cfg.depths_m))
    code = np.zeros(shape, dtype=np.uint8)
    width = np.zeros(shape, dtype=np.float32)
    coll = np.zeros(shape, dtype=bool)
    it = range(0, P, cfg.chunk_points)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="points", unit="chunk", leave=False)
    for s in it:
        e = min(P, s + cfg.chunk_points)
        code[s:e], width[s:e], coll[s:e] = _label_points(rc, pts[s:e], R, cfg)
    t_label = time.perf_counter() - t0
    if cfg.tolerance:
        mu_ok = decode_mu(code, cfg.mu_grid) <= cfg.tolerance_mu_thresh + 1e-9
        positive = (code > 0) & ~coll & mu_ok
        tol = tolerance_labels(pts, positive, cfg.tolerance_max_m, cfg.tolerance_step_m, cfg.tolerance_pos_ratio)
    else:
        tol = np.zeros(shape, dtype=np.uint8)
    elapsed = time.perf_counter() - t0
    n = int(np.prod(shape))
    # the storage precision, so fresh and cached labels are identical
    pts = pts.astype(np.float32).astype(np.float64)
    normals = normals.astype(np.float16).astype(np.float64)
    width = width.astype(np.float16)
    meta = {
        "config": cfg.to_dict(),
        "version": ANNOTATION_VERSION,
        "num_grasps": n,
        "seconds": elapsed,
        "seconds_labels": t_label,
        "grasps_per_s": n / max(elapsed, 1e-9),
        "fraction_force_closure": float((code > 0).mean()),
        "fraction_valid": float(((code > 0) & ~coll).mean()),
    }
    return ObjectLabels(pts, normals, code, width, coll, tol, meta)


# ----------------------------------------------------------------------------- cache


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def content_hash(mesh_path: str | Path, config: AnnotationConfig) -> str:
    """sha256 of the mesh file bytes + the label settings + the algorithm version."""
    h = hashlib.sha256()
    h.update(file_sha256(mesh_path).encode())
    h.update(json.dumps(config.label_dict(), sort_keys=True).encode())
    h.update(ANNOTATION_VERSION.encode())
    return h.hexdigest()


def default_cache_dir() -> Path:
    """``$SBGRASP_CACHE/grasp_labels`` or ``~/.cache/sbgrasp/grasp_labels``."""
    root = os.environ.get("SBGRASP_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "sbgrasp"
    return base / "grasp_labels"


def cache_path(name: str, mesh_path: str | Path, config: AnnotationConfig, cache_dir: str | Path | None = None) -> Path:
    key = content_hash(mesh_path, config)[:20]
    return Path(cache_dir or default_cache_dir()) / f"{name}-{key}.npz"


def annotate_object(mesh_path: str | Path, config: AnnotationConfig | None = None,
                    cache_dir: str | Path | None = None, name: str | None = None,
                    progress: bool = False) -> tuple[ObjectLabels, Path, bool]:
    """Labels of the mesh at ``mesh_path``, from the cache when its content hash matches.

    Returns ``(labels, cache file, hit)`` where ``hit`` says it was loaded, not computed.
    """
    cfg = config or AnnotationConfig()
    mesh_path = Path(mesh_path)
    name = name or mesh_path.parent.name
    path = cache_path(name, mesh_path, cfg, cache_dir)
    if path.is_file():
        try:
            return ObjectLabels.load(path), path, True
        except Exception:  # a truncated / corrupt entry: rebuild it
            path.unlink(missing_ok=True)
    labels = annotate_mesh(load_mesh(mesh_path), cfg, progress=progress)
    labels.meta.update({"name": name, "mesh_path": str(mesh_path), "mesh_sha256": file_sha256(mesh_path),
                        "content_hash": content_hash(mesh_path, cfg)})
    labels.save(path)
    return labels, path, False


#: below this many grasps to compute, annotate_library stays in one process
MIN_PARALLEL_GRASPS = 20_000_000


def _annotate_job(args):
    name, mesh_path, cfg_dict, cache_dir = args
    labels, path, hit = annotate_object(mesh_path, AnnotationConfig.from_dict(cfg_dict), cache_dir, name)
    return name, str(path), hit, float(labels.meta.get("seconds", 0.0)), int(labels.meta["num_grasps"])


def annotate_library(objects, config: AnnotationConfig | None = None, cache_dir: str | Path | None = None,
                     workers: int = 1, progress: bool = True) -> dict[str, dict]:
    """Label many objects (``ObjectInfo``-like: ``.name``, ``.visual_mesh_path``), ``workers`` processes.

    Returns ``{name: {"path", "hit", "seconds", "num_grasps"}}``.
    """
    cfg = config or AnnotationConfig()
    jobs = [(o.name, str(o.visual_mesh_path), cfg.to_dict(), str(cache_dir) if cache_dir else None) for o in objects]
    # worker processes cost a few seconds to start (open3d import): only worth it for real work
    misses = sum(not cache_path(o.name, o.visual_mesh_path, cfg, cache_dir).is_file() for o in objects)
    if misses * cfg.grasps_per_object < MIN_PARALLEL_GRASPS:
        workers = 1
    out: dict[str, dict] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="annotate objects", unit="obj")
    from sbgrasp.core.numerics import needs_portable_child, portable_spawn_pool

    if (workers <= 1 or len(jobs) <= 1) and not (misses and needs_portable_child()):
        results = map(_annotate_job, jobs)
        pool = None
    else:  # workers; also for one, when this process rounds unportably (core.numerics)
        pool = portable_spawn_pool(min(workers, len(jobs)))
        results = pool.imap_unordered(_annotate_job, jobs)
    try:
        for name, path, hit, secs, n in results:
            out[name] = {"path": path, "hit": hit, "seconds": secs, "num_grasps": n}
            if bar is not None:
                bar.update(1)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
        if bar is not None:
            bar.close()
    return out


# ----------------------------------------------------------------------------- grasps out


def label_grasps(labels: ObjectLabels, index: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                 T_frame_obj: np.ndarray | None = None, scores: np.ndarray | None = None,
                 object_id: int = -1, width: str = "open") -> np.ndarray:
    """17-float GraspNet rows for label entries ``index = (p, v, a, d)`` expressed in another frame.

    ``width="open"`` gives the collision-checked opening (contact width + clearance),
    ``"contact"`` the contact distance. Scores default to ``1.1 - mu``.
    """
    from sbgrasp.grasp import GRASP_HEIGHT_M

    cfg = labels.config
    p, v, a, d = (np.asarray(i, dtype=np.int64) for i in index)
    R = grasp_rotations(cfg.num_views, cfg.num_angles)[v, a]
    t = labels.points[p]
    w = (labels.open_width() if width == "open" else labels.width.astype(np.float32))[p, v, a, d]
    if scores is None:
        scores = 1.1 - labels.mu[p, v, a, d]
    if T_frame_obj is not None:
        T = np.asarray(T_frame_obj, dtype=np.float64)
        R = T[:3, :3][None] @ R
        t = t @ T[:3, :3].T + T[:3, 3]
    n = len(p)
    out = np.zeros((n, 17))
    out[:, 0] = scores
    out[:, 1] = w
    out[:, 2] = GRASP_HEIGHT_M
    out[:, 3] = np.asarray(cfg.depths_m)[d]
    out[:, 4:13] = R.reshape(n, 9)
    out[:, 13:16] = t
    out[:, 16] = object_id
    return out

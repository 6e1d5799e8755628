"""AP of GraspNet-format grasps on our test frames: the graspnetAPI protocol and its scale variant.

Standard protocol (graspnetAPI ``eval_scene`` / ``eval_grasp``), per frame:

1. clip widths to [0, 0.10] m;
2. grasp NMS: in descending score order, drop a grasp within 0.03 m (translation) *and*
   30 deg (rotation angle of R_i^T R_j) of a kept one;
3. assign each grasp to the object with the nearest model point (models: mesh surface
   points at 0.008 m voxels, posed in the camera frame);
4. keep the top 10 grasps per object (by score);
5. collision: the box gripper (height 0.02, finger width 0.01, palm depth 0.02) against
   all model points and a table cloud (1 x 1 x 0.05 m at 0.008 m below the table top),
   cropped to the object's box +- 0.05 m; fewer than 10 points between the fingers is an
   empty grasp and fails too;
6. force closure: jaws close from +-width/2 along the closing axis through the point at
   x = depth onto the assigned object's mesh; the score is the smallest mu in
   0.2, 0.4, ..., 1.2 that passes the antipodal test, -1 otherwise;
7. sort the frame's grasps by score; precision@k for k = 1..50 and each mu is the number
   of the first k grasps with 0 < score <= mu, divided by k (fewer than k grasps: all of
   them, still divided by k).

AP = mean over k, mu and frames (in %); AP_0.8 and AP_0.4 use mu = 0.8 / 0.4 only.

Scale variant (AP_S / AP_M / AP_L): before step 2 keep only grasps whose clipped width is
small (< 0.04 m), medium (0.04-0.07) or large (>= 0.07); keep the top 5 per object and use
k = 1..20. The two are reported side by side and never averaged together: the scale
numbers are not comparable to the top-50 AP.

Grasp files: ``GRASPS/<scene_id>/<frame:04d>.npy``, N x 17 GraspNet rows in the camera
frame (see :mod:`sbgrasp.data.layout`). A missing file counts as a frame with no grasps.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sbgrasp.geometry.collision import DEFAULT_GRIPPER, GripperGeometry, point_collisions, surface_points
from sbgrasp.geometry.force_closure import (
    EVAL_MU_GRID, MeshRaycaster, antipodal_min_mu, find_contacts, smallest_passing_mu,
)

SCALE_NAMES = ("S", "M", "L")


@dataclass(frozen=True)
class APConfig:
    """graspnetAPI settings (see the module docstring)."""

    top_k: int = 50
    per_object: int = 10
    mu_list: tuple = EVAL_MU_GRID
    nms_translation_m: float = 0.03
    nms_rotation_deg: float = 30.0
    max_width_m: float = 0.10
    model_voxel_m: float = 0.008
    table_size_m: tuple = (1.0, 1.0, 0.05)
    table_grid_m: float = 0.008
    empty_thresh: int = 10
    outlier_m: float = 0.05
    gripper: GripperGeometry = field(default_factory=GripperGeometry)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["mu_list"] = list(self.mu_list)
        d["table_size_m"] = list(self.table_size_m)
        return d


@dataclass(frozen=True)
class ScaleAPConfig:
    """Scale split: width bins and the smaller per-object / top-k cut-offs."""

    bins_m: tuple = (0.04, 0.07)
    per_object: int = 5
    top_k: int = 20

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["bins_m"] = list(self.bins_m)
        return d


# ----------------------------------------------------------------------------- per-object assets


class ObjectModel:
    """Evaluation model of one object: voxelised surface points and a ray caster (object frame)."""

    def __init__(self, mesh, voxel_m: float = 0.008, seed: int = 0):
        self.points = surface_points(mesh, voxel_m, seed=seed, spacing_m=0.001)
        self.raycaster = MeshRaycaster.from_trimesh(mesh, nthreads=1)


_MODELS: dict = {}


def object_model(mesh_path: str | Path, voxel_m: float = 0.008) -> ObjectModel:
    key = (str(mesh_path), voxel_m)
    if key not in _MODELS:
        from sbgrasp.assets.meshes import load_mesh

        _MODELS[key] = ObjectModel(load_mesh(mesh_path), voxel_m)
    return _MODELS[key]


def table_points(T_world_cam: np.ndarray, centre_m=(0.5, 0.0, 0.0), size_m=(1.0, 1.0, 0.05),
                 grid_m: float = 0.008) -> np.ndarray:
    """graspnetAPI's table cloud (top face at the table top, extending ``size_m[2]`` below), camera frame."""
    lx, ly, lz = size_m
    xs = np.linspace(0, lx, int(lx / grid_m)) - lx / 2 + centre_m[0]
    ys = np.linspace(0, ly, int(ly / grid_m)) - ly / 2 + centre_m[1]
    zs = np.linspace(0, lz, int(lz / grid_m)) - lz + centre_m[2]
    X, Y, Z = np.meshgrid(xs, ys, zs, indexing="xy")
    pw = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    T = np.asarray(T_world_cam, dtype=np.float64)
    return (pw - T[:3, 3]) @ T[:3, :3]


# ----------------------------------------------------------------------------- protocol steps


def read_grasp_file(path: str | Path, max_width_m: float = 0.10) -> np.ndarray:
    """Read an N x 17 GraspNet ``.npy`` for evaluation: widths are clipped to [0, max] (as
    graspnetAPI does) *before* validation, so over-wide predictions are scored, not rejected."""
    from sbgrasp.grasp import GraspFormatError, validate_grasp_array

    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise GraspFormatError(f"cannot read grasp file {path}: {exc}") from exc
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim == 2 and arr.shape[0] == 0:
        return np.zeros((0, 17))
    if arr.ndim != 2 or arr.shape[1] != 17:
        raise GraspFormatError(f"{path}: grasp array must have shape (N, 17), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise GraspFormatError(f"{path}: non-finite values")
    arr = clip_widths(arr, max_width_m)
    try:
        return validate_grasp_array(arr, rotation_tol=1e-2, max_width_m=max_width_m + 1e-6)
    except GraspFormatError as exc:
        raise GraspFormatError(f"{path}: {exc}") from exc


def clip_widths(grasps: np.ndarray, max_width_m: float = 0.10) -> np.ndarray:
    g = np.array(grasps, dtype=np.float64, copy=True).reshape(-1, 17)
    g[:, 1] = np.clip(g[:, 1], 0.0, max_width_m)
    return g


def grasp_nms(grasps: np.ndarray, translation_m: float = 0.03, rotation_rad: float = np.deg2rad(30.0)) -> np.ndarray:
    """Greedy grasp NMS (graspnetAPI ``GraspGroup.nms``); returns the kept rows, by descending score."""
    g = np.asarray(grasps, dtype=np.float64).reshape(-1, 17)
    if len(g) == 0:
        return g
    g = g[np.argsort(-g[:, 0], kind="stable")]
    t = g[:, 13:16]
    R = g[:, 4:13].reshape(-1, 3, 3)
    n = len(g)
    suppressed = np.zeros(n, dtype=bool)
    keep = []
    cos_thresh = np.cos(rotation_rad)
    for i in range(n):
        if suppressed[i]:
            continue
        keep.append(i)
        if i + 1 >= n:
            break
        rest = slice(i + 1, n)
        close = np.linalg.norm(t[rest] - t[i], axis=1) < translation_m
        if not close.any():
            continue
        # rotation angle of R_i^T R_j: cos = (trace - 1) / 2
        tr = np.einsum("kl,nkl->n", R[i], R[rest])
        suppressed[rest] |= close & ((tr - 1.0) / 2.0 > cos_thresh)
    return g[np.asarray(keep)]


@dataclass
class FrameObject:
    """One object of a test frame: name, mesh-frame pose in the camera frame, evaluation model."""

    name: str
    T_cam_obj: np.ndarray
    model: ObjectModel


@dataclass
class FrameEval:
    """Per-frame outcome: the evaluated grasps (sorted by score), their scores, collisions, precision."""

    grasps: np.ndarray
    scores: np.ndarray
    collisions: np.ndarray
    object_index: np.ndarray
    precision: np.ndarray   # (top_k, len(mu_list))


def evaluate_frame(grasps: np.ndarray, objects: list[FrameObject], table_cam: np.ndarray | None,
                   config: APConfig = APConfig(), per_object: int | None = None, top_k: int | None = None,
                   width_range: tuple[float, float] | None = None) -> FrameEval:
    """graspnetAPI evaluation of one frame's grasps (camera frame); see the module docstring."""
    cfg = config
    per_object = cfg.per_object if per_object is None else per_object
    top_k = cfg.top_k if top_k is None else top_k
    mus = np.asarray(cfg.mu_list, dtype=np.float64)
    g = clip_widths(grasps, cfg.max_width_m)
    if width_range is not None:
        lo, hi = width_range
        g = g[(g[:, 1] >= lo) & (g[:, 1] < hi)]
    empty = FrameEval(np.zeros((0, 17)), np.zeros(0), np.zeros(0, bool), np.zeros(0, np.int64),
                      np.zeros((top_k, len(mus))))
    if len(g) == 0 or not objects:
        return empty
    g = grasp_nms(g, cfg.nms_translation_m, np.deg2rad(cfg.nms_rotation_deg))
    # models in the camera frame; assign grasps to the nearest model point
    from scipy.spatial import cKDTree

    posed = [o.model.points @ o.T_cam_obj[:3, :3].T + o.T_cam_obj[:3, 3] for o in objects]
    seg = np.concatenate([np.full(len(p), i) for i, p in enumerate(posed)])
    scene = np.concatenate(posed)
    owner = seg[cKDTree(scene).query(g[:, 13:16], k=1)[1]]
    scene_all = scene if table_cam is None else np.concatenate([scene, table_cam])
    sel_g, sel_s, sel_c, sel_o = [], [], [], []
    for i, obj in enumerate(objects):
        gi = g[owner == i]
        if len(gi) == 0:
            continue
        gi = gi[np.argsort(-gi[:, 0], kind="stable")][:per_object]
        R = gi[:, 4:13].reshape(-1, 3, 3)
        t = gi[:, 13:16]
        w, d = gi[:, 1], gi[:, 3]
        # workspace crop around the object, then the point test
        lo = posed[i].min(axis=0) - cfg.outlier_m
        hi = posed[i].max(axis=0) + cfg.outlier_m
        ws = scene_all[np.all((scene_all > lo) & (scene_all < hi), axis=1)]
        coll, emp, _ = point_collisions(ws, R, t, w, d, cfg.gripper, cfg.empty_thresh)
        coll = coll | emp
        scores = np.full(len(gi), -1.0)
        ok = np.flatnonzero(~coll)
        if len(ok):
            T = obj.T_cam_obj
            Rinv = T[:3, :3].T
            centres = t[ok] + d[ok, None] * R[ok, :, 0]
            c_obj = (centres - T[:3, 3]) @ Rinv.T
            y_obj = R[ok, :, 1] @ Rinv.T
            con = find_contacts(obj.model.raycaster, c_obj, y_obj, w[ok])
            m = antipodal_min_mu(con["c1"], con["n1"], con["c2"], con["n2"])
            m = np.where(con["found"], m, np.inf)
            s = smallest_passing_mu(m, cfg.mu_list)
            scores[ok] = np.where(np.isfinite(s), s, -1.0)
        sel_g.append(gi)
        sel_s.append(scores)
        sel_c.append(coll)
        sel_o.append(np.full(len(gi), i))
    if not sel_g:
        return empty
    G = np.concatenate(sel_g)
    S = np.concatenate(sel_s)
    C = np.concatenate(sel_c)
    O = np.concatenate(sel_o)
    order = np.argsort(-G[:, 0], kind="stable")
    G, S, C, O = G[order], S[order], C[order], O[order]
    return FrameEval(G, S, C, O, precision_at_k(S, mus, top_k))


def precision_at_k(scores: np.ndarray, mus: np.ndarray, top_k: int) -> np.ndarray:
    """(top_k, len(mus)): fraction of the first k scores with 0 < s <= mu (divided by k)."""
    s = np.asarray(scores, dtype=np.float64)
    out = np.zeros((top_k, len(mus)))
    for j, mu in enumerate(mus):
        good = ((s > 0) & (s <= mu + 1e-9)).astype(np.float64)
        csum = np.cumsum(good)
        for k in range(top_k):
            n = min(k + 1, len(s))
            out[k, j] = (csum[n - 1] if n > 0 else 0.0) / (k + 1)
    return out


# ----------------------------------------------------------------------------- datasets


def _frame_objects(ds, sid: str, frame, voxel_m: float) -> list[FrameObject]:
    return [FrameObject(name, frame.T_cam_obj[k], object_model(ds.object_mesh_path(name), voxel_m))
            for k, name in enumerate(frame.object_names)]


def summarize(precisions: list[np.ndarray], mus) -> dict:
    """AP numbers (in %) from per-frame precision arrays."""
    mus = list(mus)
    if not precisions:
        return {"AP": None, "AP_0.8": None, "AP_0.4": None, "frames": 0}
    P = np.stack(precisions)  # (frames, k, mu)
    out = {"AP": 100.0 * float(P.mean()), "frames": len(precisions)}
    for mu in (0.8, 0.4):
        if any(abs(mu - m) < 1e-9 for m in mus):
            j = int(np.argmin(np.abs(np.asarray(mus) - mu)))
            out[f"AP_{mu}"] = 100.0 * float(P[:, :, j].mean())
    out["AP_per_mu"] = {f"{m:.1f}": 100.0 * float(P[:, :, j].mean()) for j, m in enumerate(mus)}
    return out


def evaluate(grasps_dir: str | Path, data_dir: str | Path, split: str | None = None,
             config: APConfig = APConfig(), scale_config: ScaleAPConfig | None = ScaleAPConfig(),
             scenes: list[str] | None = None, progress: bool = False, strict: bool = False) -> dict:
    """Evaluate ``grasps_dir`` on the test frames of ``data_dir`` (split seen / similar / novel, or all).

    Returns a report dict: ``standard`` (AP, AP_0.8, AP_0.4, per-mu), ``scale`` (AP_S, AP_M,
    AP_L, their mean) per split and overall, ``per_frame`` (each frame's AP and AP_S/M/L),
    plus counts and the settings.
    """
    from sbgrasp.data.layout import DatasetDir

    ds = DatasetDir(data_dir)
    gdir = Path(grasps_dir)
    splits = [split] if split else ["seen", "similar", "novel"]
    t0 = time.perf_counter()
    report: dict = {"grasps_dir": str(gdir), "data_dir": str(data_dir), "config": config.to_dict(),
                    "scale_config": scale_config.to_dict() if scale_config else None, "splits": {}}
    all_std, all_scale = [], {c: [] for c in SCALE_NAMES}
    missing = 0
    n_grasps = 0
    per_frame: list[dict] = []
    for sp in splits:
        sids = scenes if scenes is not None else ds.scenes(sp)
        std, sc = [], {c: [] for c in SCALE_NAMES}
        items = [(sid, f) for sid in sids for f in ds.frames(sid)]
        it = items
        if progress:
            from tqdm import tqdm

            it = tqdm(items, desc=f"eval {sp}", unit="frame")
        for sid, f in it:
            path = gdir / sid / f"{f:04d}.npy"
            if path.is_file():
                grasps = read_grasp_file(path, config.max_width_m)
            else:
                if strict:
                    raise FileNotFoundError(f"no grasp file {path}")
                missing += 1
                grasps = np.zeros((0, 17))
            n_grasps += len(grasps)
            frame = ds.load_frame(sid, f)
            objs = _frame_objects(ds, sid, frame, config.model_voxel_m)
            info = ds.scene_info(sid)
            table = table_points(frame.T_world_cam, _table_centre(info), config.table_size_m, config.table_grid_m)
            std.append(evaluate_frame(grasps, objs, table, config).precision)
            rec = {"split": sp, "scene_id": sid, "frame": int(f), "AP": 100.0 * float(std[-1].mean())}
            if scale_config is not None:
                b0, b1 = scale_config.bins_m
                for c, rng in zip(SCALE_NAMES, ((-np.inf, b0), (b0, b1), (b1, np.inf))):
                    sc[c].append(evaluate_frame(grasps, objs, table, config, per_object=scale_config.per_object,
                                                top_k=scale_config.top_k, width_range=rng).precision)
                    rec[f"AP_{c}"] = 100.0 * float(sc[c][-1].mean())
            per_frame.append(rec)
        entry = {"standard": summarize(std, config.mu_list), "scenes": len(sids)}
        all_std += std
        if scale_config is not None:
            entry["scale"] = _scale_summary(sc, config.mu_list)
            for c in SCALE_NAMES:
                all_scale[c] += sc[c]
        report["splits"][sp] = entry
    report["overall"] = {"standard": summarize(all_std, config.mu_list)}
    if scale_config is not None:
        report["overall"]["scale"] = _scale_summary(all_scale, config.mu_list)
    report["per_frame"] = per_frame  # AP (and AP_S/M/L) of each frame: the unit paired tests work on
    report["missing_grasp_files"] = missing
    report["meshes_changed"] = _changed_meshes(ds)
    report["num_grasps"] = n_grasps
    report["seconds"] = time.perf_counter() - t0
    return report


def _changed_meshes(ds) -> list[str]:
    """Objects whose mesh file no longer matches the sha256 recorded when the dataset was made."""
    from sbgrasp.data.annotate import file_sha256

    changed = []
    for name, rec in ds.manifest.get("objects", {}).items():
        p = rec.get("mesh_path")
        if p and Path(p).is_file() and rec.get("mesh_sha256") and file_sha256(p) != rec["mesh_sha256"]:
            changed.append(name)
    return changed


def _table_centre(info: dict):
    c = info.get("workspace_centre_m") or (0.5, 0.0, info.get("table_z_m", 0.0))
    return (float(c[0]), float(c[1]), float(info.get("table_z_m", c[2])))


def _scale_summary(sc: dict, mus) -> dict:
    out = {}
    for c in SCALE_NAMES:
        out[f"AP_{c}"] = summarize(sc[c], mus)["AP"]
    vals = [out[f"AP_{c}"] for c in SCALE_NAMES]
    out["mean"] = None if any(v is None for v in vals) else float(np.mean(vals))
    return out


def _fmt(v) -> str:
    return "      -" if v is None else f"{v:7.2f}"


def format_report(report: dict) -> str:
    """Two side-by-side tables: the standard AP (top 50) and the scale AP (top 20); never mixed."""
    lines = ["split      | AP      AP_0.8  AP_0.4  | AP_S    AP_M    AP_L    mean(S,M,L)",
             "-----------+--------------------------+-----------------------------------"]
    rows = list(report["splits"].items()) + [("overall", report["overall"])]
    for name, e in rows:
        s = e["standard"]
        left = f"{_fmt(s['AP'])} {_fmt(s.get('AP_0.8'))} {_fmt(s.get('AP_0.4'))}"
        if "scale" in e:
            c = e["scale"]
            right = f"{_fmt(c['AP_S'])} {_fmt(c['AP_M'])} {_fmt(c['AP_L'])} {_fmt(c['mean'])}"
        else:
            right = "   (scale variant off)"
        lines.append(f"{name:<10} | {left} | {right}")
    lines.append("standard: graspnetAPI top-50 AP (10 per object, k = 1..50); "
                 "scale: width-filtered, 5 per object, k = 1..20 (not comparable to the standard AP)")
    if report.get("meshes_changed"):
        lines.append(f"warning: meshes changed since the dataset was generated: {', '.join(report['meshes_changed'])}")
    if report.get("missing_grasp_files"):
        lines.append(f"warning: {report['missing_grasp_files']} frames had no grasp file (scored as empty)")
    return "\n".join(lines)


def save_report(report: dict, path: str | Path) -> None:
    Path(path).write_text(json.dumps(report, indent=1))


__all__ = [
    "APConfig", "ScaleAPConfig", "ObjectModel", "object_model", "table_points", "clip_widths", "grasp_nms",
    "FrameObject", "FrameEval", "evaluate_frame", "precision_at_k", "evaluate", "summarize", "format_report",
    "save_report", "DEFAULT_GRIPPER",
]

"""Training samples: a torch ``Dataset`` over the frames of a generated dataset.

Each item is one frame (``GraspDataset[i]``), as a dict:

``point_clouds`` (N, 3) float32
    N points (camera frame, after augmentation) drawn from the depth cloud inside the
    workspace mask (the foreground's box in the table-aligned world frame, +-0.02 m),
    with replacement if fewer; noisy depth, or the Noisy-clean Mix when ``ncm=True``.
``cloud_labels`` (N,) int64 / ``objectness_label`` (N,) int64
    instance label per point (0 = table / background, k = ``object_names[k-1]``) and ``> 0``.
``object_names`` list[str], ``object_poses`` (K, 3, 4) float32
    mesh-frame poses in the (augmented) camera frame (a flip makes them reflections).
``grasp_points`` list of (P_k, 3) float32
    labelled points of object k in the camera frame: only visible ones (within 0.01 m of
    the object's sampled points), at most ``grasp_points_per_object`` (seeded choice).
``grasp_mu`` / ``grasp_widths`` / ``grasp_tolerance`` lists of (P_k, V, A, D) float32
    minimal passing friction (0 = no grasp: no force closure, self-collision or **scene
    collision** with the other objects / table), jaw opening (m; contact width + clearance,
    :func:`sbgrasp.grasp.jaw_opening`), tolerance (m). With
    ``label_frame="camera"`` (default) the (V, A) axes index the *camera-frame* template
    grasps -- view ``v`` of :func:`sbgrasp.grasp.generate_views`, angle ``a * pi / A``,
    rotation ``rotation_from_approach(-views[v], angle)`` in the augmented camera frame --
    each taking the label of the nearest object-frame (view, angle) (angles modulo pi,
    the jaws are symmetric). ``label_frame="object"`` keeps the object-frame grid
    (GraspNet-baseline style: the model remaps with ``object_poses``).
``grasp_best_width`` list of (P_k,) float32, ``grasp_sbl_weight`` list of (P_k,) float32
    the SBL inputs: width of each point's best grasp (-1 if none) and, when a histogram is
    given, its weight ``W_i`` (1 for negatives); see :mod:`sbgrasp.data.histogram`.
``scene_id``, ``frame``, ``augment`` ({"flip": bool, "angle_rad": float}), ``ncm`` (label -> source)

Scores: :func:`mu_to_score` turns a batch of mu into ``ln(u_max / mu)`` (0 where mu = 0),
u_max the largest mu of the batch. Everything random draws from
``np.random.default_rng([seed, epoch, index])``: the same seed and epoch give the same item.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sbgrasp.data.annotate import grasp_rotations
from sbgrasp.data.frame_labels import FrameLabelSource
from sbgrasp.data.histogram import best_widths, load_histogram, sample_weights
from sbgrasp.data.layout import DatasetDir
from sbgrasp.data.ncm import noisy_clean_mix
from sbgrasp.grasp import generate_views, rotation_from_approach


@dataclass(frozen=True)
class SampleConfig:
    """How training samples are drawn (units in names; saved by trainers with their runs).

    num_points: N; workspace_margin_m: foreground box margin; ncm / ncm_keep_noisy_p:
    Noisy-clean Mix; augment: flip x (p = flip_p) and rotation about the camera x axis
    (uniform +-rotate_deg); grasp_points_per_object: cap (None = all visible);
    visible_thresh_m: grasp point visibility distance; label_frame: "camera" | "object";
    clean_depth: sample from the clean render instead of the noisy one; seed;
    compact_labels: return ``grasp_mu_code`` (uint8 codes of the label mu grid, 0 = no grasp)
    with float16 widths / tolerances instead of float32 ``grasp_mu`` / widths / tolerances
    (the same labels, 4x less memory to remap, copy and collate: what the trainer uses);
    single_object_crop_p: the share of samples whose crop is the box of one object drawn at random
    (at least ``SINGLE_CROP_MIN_POINTS`` visible points) +- the margin instead of the whole pile's:
    the small, densely sampled crops of an object lying alone in the cell (0: never; the default
    draws nothing extra, so samples stay what they were).
    """

    num_points: int = 20000
    workspace_margin_m: float = 0.02
    ncm: bool = False
    ncm_keep_noisy_p: float = 0.75
    augment: bool = True
    flip_p: float = 0.5
    rotate_deg: float = 30.0
    grasp_points_per_object: int | None = 64
    visible_thresh_m: float = 0.01
    label_frame: str = "camera"
    clean_depth: bool = False
    seed: int = 0
    compact_labels: bool = False
    single_object_crop_p: float = 0.0

    def __post_init__(self):
        if self.label_frame not in ("camera", "object"):
            raise ValueError(f"label_frame must be 'camera' or 'object', got {self.label_frame!r}")
        if not 0.0 <= self.single_object_crop_p <= 1.0:
            raise ValueError(f"single_object_crop_p must be in [0, 1], got {self.single_object_crop_p!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


SINGLE_CROP_MIN_POINTS = 50  # an object needs this many visible points to be a single-object crop

_TEMPLATE_CACHE: dict = {}


def _templates(V: int, A: int):
    key = (V, A)
    if key not in _TEMPLATE_CACHE:
        R = grasp_rotations(V, A)                                  # (V, A, 3, 3)
        views = generate_views(V)
        R0 = rotation_from_approach(-views, np.zeros(V))           # (V, 3, 3) angle-0 frames
        _TEMPLATE_CACHE[key] = (R, views, R0)
    return _TEMPLATE_CACHE[key]


def view_angle_remap(R_cam_obj: np.ndarray, num_views: int, num_angles: int) -> tuple[np.ndarray, np.ndarray]:
    """For each camera-frame template grasp (v, a): the nearest object-frame (view, angle) indices.

    ``R_cam_obj`` (3x3, orthogonal; may be a reflection) maps object to camera directions.
    Returns ``(view_idx, angle_idx)``, each (V, A) int64. Angles are matched modulo pi.
    """
    R, views, R0 = _templates(num_views, num_angles)
    M = np.asarray(R_cam_obj, dtype=np.float64)
    Minv = M.T  # orthogonal
    a_c = R[..., 0].reshape(-1, 3)
    y_c = R[..., 1].reshape(-1, 3)
    a_o = a_c @ Minv.T
    y_o = y_c @ Minv.T
    v_o = np.argmax(a_o @ (-views).T, axis=1)                  # nearest approach direction
    y0 = R0[v_o][:, :, 1]
    z0 = R0[v_o][:, :, 2]
    theta = np.arctan2(np.einsum("ij,ij->i", y_o, z0), np.einsum("ij,ij->i", y_o, y0))
    step = np.pi / num_angles
    k = np.round(np.mod(theta, np.pi) / step).astype(np.int64) % num_angles
    return v_o.reshape(num_views, num_angles), k.reshape(num_views, num_angles)


def mu_to_score(mu, u_max=None):
    """GraspNet score labels ``ln(u_max / mu)`` (0 where mu <= 0); numpy or torch; u_max = batch max."""
    try:
        import torch

        if isinstance(mu, torch.Tensor):
            um = mu.max() if u_max is None else torch.as_tensor(u_max, dtype=mu.dtype)
            pos = mu > 0
            out = torch.zeros_like(mu)
            out[pos] = torch.log(um / mu[pos])
            return out
    except ImportError:  # pragma: no cover
        pass
    m = np.asarray(mu, dtype=np.float32)
    um = m.max() if u_max is None else np.float32(u_max)
    out = np.zeros_like(m)
    pos = m > 0
    out[pos] = np.log(um / m[pos])
    return out


def nearest_grasp_points(seed_xyz, grasp_points):
    """Index of the nearest labelled grasp point for each seed (numpy or torch, (M, 3) x (G, 3))."""
    try:
        import torch

        if isinstance(seed_xyz, torch.Tensor):
            return torch.cdist(seed_xyz[None].float(), torch.as_tensor(grasp_points)[None].float())[0].argmin(dim=1)
    except ImportError:  # pragma: no cover
        pass
    from scipy.spatial import cKDTree

    return cKDTree(np.asarray(grasp_points)).query(np.asarray(seed_xyz), k=1)[1]


def workspace_box(points_cam: np.ndarray, labels: np.ndarray, T_world_cam: np.ndarray, margin_m: float):
    """(lo, hi) world-frame box of the foreground (labels > 0) +- margin; None without foreground."""
    fg = labels > 0
    if not fg.any():
        return None
    pw = points_cam[fg] @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    return pw.min(axis=0) - margin_m, pw.max(axis=0) + margin_m


def in_box(points_cam: np.ndarray, T_world_cam: np.ndarray, box) -> np.ndarray:
    if box is None:
        return np.ones(len(points_cam), dtype=bool)
    pw = points_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    return np.all((pw >= box[0]) & (pw <= box[1]), axis=1)


def workspace_mask(points_cam: np.ndarray, labels: np.ndarray, T_world_cam: np.ndarray, margin_m: float) -> np.ndarray:
    """Points inside the foreground's (labels > 0) box in the world (table-aligned) frame, +- margin."""
    return in_box(points_cam, T_world_cam, workspace_box(points_cam, labels, T_world_cam, margin_m))


class GraspDataset:
    """Frames of one split of a generated dataset as training samples (see the module docstring).

    A ``torch.utils.data.Dataset`` (duck-typed: ``__len__`` / ``__getitem__``); use
    :func:`collate_fn` with a DataLoader. ``set_epoch(e)`` changes the random draws.
    """

    def __init__(self, root: str | Path, split: str = "train", config: SampleConfig | None = None,
                 histogram: str | Path | dict | None = None, scenes: list[str] | None = None):
        self.ds = DatasetDir(root)
        self.split = split
        self.config = config or SampleConfig()
        self.items = [(sid, f) for sid in (scenes or self.ds.scenes(split)) for f in self.ds.frames(sid)]
        self.labels = FrameLabelSource(self.ds)
        if histogram is None or isinstance(histogram, dict):
            self.histogram = histogram
        else:
            self.histogram = load_histogram(histogram)
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def rng(self, index: int) -> np.random.Generator:
        return np.random.default_rng([int(self.config.seed), self.epoch, int(index)])

    def __getitem__(self, index: int) -> dict:
        cfg = self.config
        sid, f = self.items[index]
        rng = self.rng(index)
        frame = self.ds.load_frame(sid, f)
        pts, lab = frame.cloud(clean=cfg.clean_depth)
        crop_labels = lab
        if cfg.single_object_crop_p > 0 and rng.random() < cfg.single_object_crop_p:
            ids, counts = np.unique(lab[lab > 0], return_counts=True)
            ids = ids[counts >= SINGLE_CROP_MIN_POINTS]
            if len(ids):
                crop_labels = (lab == rng.choice(ids)).astype(lab.dtype)
        box = workspace_box(pts, crop_labels, frame.T_world_cam, cfg.workspace_margin_m)
        mask = in_box(pts, frame.T_world_cam, box)
        pts, lab = pts[mask], lab[mask]
        ncm_choice = None
        if cfg.ncm:
            cp = frame.clean_points.astype(np.float64)
            cl = frame.clean_labels
            cmask = in_box(cp, frame.T_world_cam, box)
            pts, lab, ncm_choice = noisy_clean_mix(pts, lab, cp[cmask], cl[cmask], rng, cfg.ncm_keep_noisy_p)
            pts = pts.astype(np.float64)
        n = len(pts)
        if n == 0:
            raise ValueError(f"{sid} frame {f}: empty point cloud")
        idx = rng.choice(n, cfg.num_points, replace=n < cfg.num_points)
        cloud, seg = pts[idx], lab[idx]
        # augmentation (camera frame): flip x, then rotate about the camera x axis
        A = np.eye(3)
        flip = False
        angle = 0.0
        if cfg.augment:
            flip = bool(rng.random() < cfg.flip_p)
            if flip:
                A = np.diag([-1.0, 1.0, 1.0]) @ A
            angle = float(rng.uniform(-1.0, 1.0) * np.deg2rad(cfg.rotate_deg))
            c, s = np.cos(angle), np.sin(angle)
            A = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]]) @ A
        cloud_aug = cloud @ A.T
        out = {
            "point_clouds": cloud_aug.astype(np.float32),
            "cloud_labels": seg.astype(np.int64),
            "objectness_label": (seg > 0).astype(np.int64),
            "object_names": list(frame.object_names),
            "scene_id": sid, "frame": int(f),
            "augment": {"flip": flip, "angle_rad": angle, "matrix": A.astype(np.float32)},
            "ncm": ncm_choice,
        }
        poses, gpts, gmu, gw, gtol, gbest, gsbl = [], [], [], [], [], [], []
        for k, name in enumerate(frame.object_names):
            T = frame.T_cam_obj[k]
            T_aug = np.eye(4)
            T_aug[:3, :3] = A @ T[:3, :3]
            T_aug[:3, 3] = A @ T[:3, 3]
            poses.append(T_aug[:3, :4])
            P_obj = self.labels.points(name).astype(np.float64)
            gp_cam = P_obj @ T[:3, :3].T + T[:3, 3]
            obj_cloud = cloud[seg == k + 1]
            if len(obj_cloud):
                from scipy.spatial import cKDTree

                d, _ = cKDTree(obj_cloud).query(gp_cam, k=1, distance_upper_bound=cfg.visible_thresh_m)
                vis = np.flatnonzero(np.isfinite(d))
            else:
                vis = np.zeros(0, dtype=np.int64)
            cap = cfg.grasp_points_per_object
            if cap is not None and len(vis) > cap:
                vis = np.sort(rng.choice(vis, cap, replace=False))
            if cfg.compact_labels:
                L = self.labels.codes(name, sid, vis)
                mu, w, tol = L["code"], L["width"], L["tolerance"]
                grid = L["grid"]
            else:
                L = self.labels.labels(name, sid, vis)
                mu, w, tol = L["mu"], L["width"], L["tolerance"]
            if cfg.label_frame == "camera" and len(vis):
                V, Aa = mu.shape[1], mu.shape[2]
                vi, ai = view_angle_remap(T_aug[:3, :3], V, Aa)
                mu, w, tol = mu[:, vi, ai, :], w[:, vi, ai, :], tol[:, vi, ai, :]
            bw = best_widths(mu, w)  # smallest positive code = smallest positive mu: same best grasp
            gpts.append((gp_cam[vis] @ A.T).astype(np.float32))
            dt = np.float16 if cfg.compact_labels else np.float32
            gmu.append(np.ascontiguousarray(mu, dtype=np.uint8 if cfg.compact_labels else np.float32))
            gw.append(np.ascontiguousarray(w, dtype=dt))
            gtol.append(np.ascontiguousarray(tol, dtype=dt))
            gbest.append(bw)
            if self.histogram is not None:
                gsbl.append(sample_weights(bw, self.histogram))
        out["object_poses"] = np.asarray(poses, dtype=np.float32).reshape(-1, 3, 4)
        out.update({"grasp_points": gpts, "grasp_mu_code" if cfg.compact_labels else "grasp_mu": gmu,
                    "grasp_widths": gw, "grasp_tolerance": gtol, "grasp_best_width": gbest})
        if cfg.compact_labels:
            out["mu_grid"] = tuple(float(x) for x in sorted(self.labels._compact(frame.object_names[0])["grid"])) \
                if frame.object_names else ()
        if self.histogram is not None:
            out["grasp_sbl_weight"] = gsbl
        return out


_STACK_KEYS = ("point_clouds", "cloud_labels", "objectness_label")


def collate_fn(batch: list[dict]) -> dict:
    """Stack the fixed-size arrays into tensors; keep per-object lists as lists of tensors."""
    import torch

    out: dict = {}
    for key in batch[0]:
        vals = [b[key] for b in batch]
        if key in _STACK_KEYS:
            out[key] = torch.from_numpy(np.stack(vals))
        elif key in ("grasp_points", "grasp_mu", "grasp_mu_code", "grasp_widths", "grasp_tolerance", "grasp_best_width",
                     "grasp_sbl_weight"):
            out[key] = [[torch.from_numpy(np.asarray(x)) for x in v] for v in vals]
        elif key == "object_poses":
            out[key] = [torch.from_numpy(v) for v in vals]
        else:
            out[key] = vals
    return out

"""Ground-truth grasps of a stored frame in the GraspNet 17-float format (camera frame).

Used by the AP tests (ground truth must score high) and by anyone who wants an upper
bound or an oracle on a dataset. Valid labels only: force closure within the label mu
grid, no self-collision and no scene collision; widths are the collision-checked
opening (contact width + clearance); scores are ``1.1 - mu`` so the most robust grasps
rank first.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sbgrasp.data.annotate import grasp_rotations
from sbgrasp.data.frame_labels import FrameLabelSource
from sbgrasp.data.layout import DatasetDir
from sbgrasp.grasp import GRASP_HEIGHT_M, save_grasps


def frame_ground_truth(ds: DatasetDir, sid: str, frame: int, per_object: int | None = 50, seed: int = 0,
                       labels: FrameLabelSource | None = None, max_mu: float | None = None) -> np.ndarray:
    """(N, 17) valid ground-truth grasps of every object in a frame (``per_object`` drawn per object)."""
    src = labels or FrameLabelSource(ds)
    fr = ds.load_frame(sid, frame)
    rng = np.random.default_rng([seed, frame])
    rows = []
    for k, name in enumerate(fr.object_names):
        L = src.labels(name, sid)
        mu = L["mu"]
        ok = mu > 0
        if max_mu is not None:
            ok &= mu <= max_mu + 1e-9
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            continue
        if per_object is not None and len(idx) > per_object:
            idx = np.sort(rng.choice(idx, per_object, replace=False))
        P, V, A, D = mu.shape
        p, v, a, d = np.unravel_index(idx, mu.shape)
        c = src._compact(name)
        cfg_depths = np.asarray(ds.manifest["config"]["annotation"]["depths_m"])
        clearance = float(ds.manifest["config"]["annotation"]["jaw_clearance_m"])
        max_w = float(ds.manifest["config"]["annotation"]["max_width_m"])
        R_obj = grasp_rotations(V, A)[v, a]
        T = fr.T_cam_obj[k]
        R = T[:3, :3][None] @ R_obj
        t = src.points(name)[p].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        # (1e-6 below the cap so the float32 .npy round trip stays within [0, 0.10])
        w = np.minimum(L["width"][p, v, a, d].astype(np.float64) + 2 * clearance, max_w - 1e-6)
        g = np.zeros((len(idx), 17))
        g[:, 0] = 1.1 - mu[p, v, a, d]
        g[:, 1] = w
        g[:, 2] = GRASP_HEIGHT_M
        g[:, 3] = cfg_depths[d]
        g[:, 4:13] = R.reshape(-1, 9)
        g[:, 13:16] = t
        g[:, 16] = k
        rows.append(g)
    return np.concatenate(rows) if rows else np.zeros((0, 17))


def write_ground_truth(data_dir: str | Path, out_dir: str | Path, split: str | None = None,
                       per_object: int | None = 50, seed: int = 0) -> int:
    """Write ``out_dir/<scene>/<frame>.npy`` ground truth for the test frames; returns the frame count."""
    ds = DatasetDir(data_dir)
    src = FrameLabelSource(ds)
    n = 0
    splits = [split] if split else ["seen", "similar", "novel"]
    for sp in splits:
        for sid in ds.scenes(sp):
            for f in ds.frames(sid):
                g = frame_ground_truth(ds, sid, f, per_object, seed, src)
                d = Path(out_dir) / sid
                d.mkdir(parents=True, exist_ok=True)
                save_grasps(d / f"{f:04d}.npy", g)
                n += 1
    return n

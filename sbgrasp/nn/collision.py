"""Model-free collision detection (CD) post-process, after GraspNet-baseline's ``ModelFreeCollisionDetector``.

The scene cloud is voxelised (voxel mean, 0.01 m by default). For each grasp the scene
points are moved into the gripper frame ``q = R^T (p - t)`` and counted in four boxes, all
``height`` thick along z:

- two fingers: ``depth - 0.06 < x < depth``, ``width/2 < |y| < width/2 + 0.01``;
- the palm: ``depth - 0.07 < x <= depth - 0.06``, ``|y| < width/2 + 0.01``;
- the approach corridor: ``depth - 0.07 - approach < x <= depth - 0.07``, same y range.

A grasp collides when (points in the boxes) / (box volume / voxel^3) exceeds
``collision_thresh``; it is empty when the points between the fingers
(``depth - 0.06 < x < depth``, ``|y| <= width/2``) over that region's voxel volume fall
below ``empty_thresh``. Defaults follow the paper's code: voxel 0.01, approach 0.05,
collision threshold 0.01, empty threshold 0.01.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sbgrasp.grasp import DEPTH, HEIGHT, ROT, TRANS, WIDTH

FINGER_WIDTH_M = 0.01
FINGER_LENGTH_M = 0.06


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Mean of the points in each occupied voxel (like Open3D's ``voxel_down_sample``), (n, 3) float64."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0 or voxel_m <= 0:
        return p
    keys = np.floor((p - p.min(axis=0)) / voxel_m).astype(np.int64)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, inv, counts = np.unique(flat, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    out = np.stack([np.bincount(inv, weights=p[:, j], minlength=len(counts)) for j in range(3)], axis=1)
    return out / counts[:, None]


def gripper_frame(points: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``points (N, 3)`` in each grasp's gripper frame, ``q = R^T (p - t)``: ``(G, N, 3)`` for
    rotations ``R (G, 3, 3)`` (columns = gripper x / y / z) and grasp points ``t (G, 3)``."""
    return torch.einsum("nk,gkj->gnj", points, R) - torch.einsum("gk,gkj->gj", t, R)[:, None]


@dataclass
class CollisionConfig:
    voxel_m: float = 0.01
    approach_dist_m: float = 0.05
    collision_thresh: float = 0.01
    empty_thresh: float = 0.01
    finger_width_m: float = FINGER_WIDTH_M
    finger_length_m: float = FINGER_LENGTH_M


class ModelFreeCollisionDetector:
    """``ModelFreeCollisionDetector(scene_points (N, 3), config).detect(grasps (n, 17))``
    -> ``(collision (n,), empty (n,))`` bool arrays. Same frame for scene and grasps."""

    def __init__(self, scene_points: np.ndarray, config: CollisionConfig | None = None, chunk_elems: int = 1 << 22):
        self.config = config or CollisionConfig()
        self.points = torch.from_numpy(voxel_downsample(scene_points, self.config.voxel_m)).float()
        self.chunk_elems = int(chunk_elems)

    @torch.no_grad()
    def detect(self, grasps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        g = np.asarray(grasps, dtype=np.float64).reshape(-1, 17)
        n = len(g)
        collide = np.zeros(n, dtype=bool)
        empty = np.zeros(n, dtype=bool)
        P = self.points
        if n == 0:
            return collide, empty
        if len(P) == 0:
            return collide, np.ones(n, dtype=bool)
        R = torch.from_numpy(g[:, ROT].reshape(n, 3, 3)).float()
        T = torch.from_numpy(g[:, TRANS]).float()
        h = torch.from_numpy(g[:, HEIGHT]).float()[:, None]
        d = torch.from_numpy(g[:, DEPTH]).float()[:, None]
        w = torch.from_numpy(g[:, WIDTH]).float()[:, None]
        fw, fl, ad = cfg.finger_width_m, cfg.finger_length_m, max(cfg.approach_dist_m, cfg.finger_width_m)
        v3 = cfg.voxel_m ** 3
        step = max(1, self.chunk_elems // len(P))
        for s0 in range(0, n, step):
            sl = slice(s0, s0 + step)
            q = gripper_frame(P, R[sl], T[sl])
            x, y, z = q[..., 0], q[..., 1], q[..., 2]
            hh, dd, ww = h[sl], d[sl], w[sl]
            m_h = z.abs() < hh / 2
            m_len = (x > dd - fl) & (x < dd)
            ay = y.abs()
            m_fing = m_h & m_len & (ay > ww / 2) & (ay < ww / 2 + fw)
            m_span = m_h & (ay < ww / 2 + fw)
            m_palm = m_span & (x <= dd - fl) & (x > dd - fl - fw)
            m_corr = m_span & (x <= dd - fl - fw) & (x > dd - fl - fw - ad)
            hits = (m_fing | m_palm | m_corr).sum(-1).float()
            hv = hh[:, 0]
            wv = ww[:, 0]
            vol = (2 * hv * fl * fw + hv * (wv + 2 * fw) * fw + hv * (wv + 2 * fw) * ad) / v3
            collide[sl] = (hits / (vol + 1e-6) > cfg.collision_thresh).numpy()
            inner = (m_h & m_len & (ay <= ww / 2)).sum(-1).float()
            inner_vol = hv * fl * wv / v3
            empty[sl] = (inner / (inner_vol + 1e-6) < cfg.empty_thresh).numpy()
        return collide, empty


def filter_collisions(grasps: np.ndarray, scene_points: np.ndarray, config: CollisionConfig | None = None,
                      drop_empty: bool = True) -> np.ndarray:
    """The grasps (n, 17) that neither collide nor (with ``drop_empty``) close on nothing."""
    g = np.asarray(grasps, dtype=np.float64).reshape(-1, 17)
    if len(g) == 0:
        return g
    collide, empty = ModelFreeCollisionDetector(scene_points, config).detect(g)
    keep = ~collide & (~empty if drop_empty else True)
    return g[keep]


def fit_width_to_points(grasps: np.ndarray, scene_points: np.ndarray, clearance_m: float | None = None,
                        voxel_m: float = 0.002, finger_length_m: float = FINGER_LENGTH_M,
                        finger_width_m: float = FINGER_WIDTH_M, center: bool = False, chunk: int = 32) -> np.ndarray:
    """Fit each grasp's jaws to the points they would close on: :class:`JawFit` in one call
    (see there). Returns a copy, (n, 17)."""
    return JawFit(scene_points, voxel_m, finger_length_m, finger_width_m, chunk).fit(grasps, clearance_m, center)


class JawFit:
    """Fit grasps' jaws to the points they would close on.

    ``JawFit(scene_points (N, 3), voxel_m=0.002).fit(grasps (n, 17), clearance_m, center)``: the
    scene cloud (same frame as the grasps) is voxelised once (``voxel_m``), so that one scene can
    be fitted in several calls at the cost of one.

    The points in the jaws' reach (gripper frame ``depth - finger_length < x < depth``,
    ``|z| < height / 2``, ``|y| <= width / 2 + finger_width``: between the fingers or where a
    finger would be) span ``y_lo <= y <= y_hi``. Without ``center`` the jaws stay where they are
    and the opening becomes ``2 max(|y_lo|, |y_hi|) + 2 clearance``; with ``center`` the grasp
    point moves along the closing axis to the middle of the span and the opening becomes
    ``y_hi - y_lo + 2 clearance`` (the antipodal sampler's placement). Either way the opening is
    capped at ``MAX_WIDTH_M``: a network opening too narrow for the part it is on (a finger
    would land on it) widens, one wider than needed narrows. ``clearance_m`` defaults to
    ``JAW_CLEARANCE_M`` (the one opening definition, :func:`sbgrasp.grasp.jaw_opening`). A grasp
    with no point in reach is unchanged (the CD's empty test drops it). Run the CD afterwards.
    """

    def __init__(self, scene_points: np.ndarray, voxel_m: float = 0.002, finger_length_m: float = FINGER_LENGTH_M,
                 finger_width_m: float = FINGER_WIDTH_M, chunk: int = 32):
        P = voxel_downsample(scene_points, voxel_m)
        order = np.argsort(P[:, 0], kind="stable") if len(P) else np.zeros(0, dtype=np.int64)
        self.points = P[order]                      # sorted by x: a chunk's box is a slice in x
        self._x = np.ascontiguousarray(self.points[:, 0])
        self._pt = torch.from_numpy(self.points).float()
        self.finger_length_m = float(finger_length_m)
        self.finger_width_m = float(finger_width_m)
        self.chunk = int(chunk)

    @torch.no_grad()
    def fit(self, grasps: np.ndarray, clearance_m: float | None = None, center: bool = False) -> np.ndarray:
        """The fitted copy of ``grasps (n, 17)``."""
        from sbgrasp.grasp import JAW_CLEARANCE_M, MAX_WIDTH_M

        clearance = JAW_CLEARANCE_M if clearance_m is None else float(clearance_m)
        g = np.asarray(grasps, dtype=np.float64).reshape(-1, 17).copy()
        n = len(g)
        P, Pt = self.points, self._pt
        fl, fw = self.finger_length_m, self.finger_width_m
        if n == 0 or len(P) == 0:
            return g
        R = g[:, ROT].reshape(n, 3, 3)
        t, d, h, w = g[:, TRANS], g[:, DEPTH], g[:, HEIGHT], g[:, WIDTH]
        # only points within the reach box's circumscribed sphere can be in it: grasps are taken in
        # spatially sorted chunks, each against the points inside its chunk's spheres' bounding box
        half = np.stack([np.full(n, fl / 2), w / 2 + fw, h / 2], axis=1)
        centre = t + R[:, :, 0] * (d - fl / 2)[:, None]
        radius = np.linalg.norm(half, axis=1) + 1e-6
        order = np.lexsort((centre[:, 1], np.floor(centre[:, 0] / 0.03)))
        lo = np.full(n, np.inf)
        hi = np.full(n, -np.inf)
        for s0 in range(0, n, self.chunk):
            sel = order[s0:s0 + self.chunk]
            box_lo = (centre[sel] - radius[sel, None]).min(axis=0)
            box_hi = (centre[sel] + radius[sel, None]).max(axis=0)
            i0 = int(np.searchsorted(self._x, box_lo[0], side="left"))
            i1 = int(np.searchsorted(self._x, box_hi[0], side="right"))
            sub = P[i0:i1]
            m = np.all((sub[:, 1:] >= box_lo[1:]) & (sub[:, 1:] <= box_hi[1:]), axis=1)
            if not m.any():
                continue
            pts = Pt[i0:i1][torch.from_numpy(m)]
            q = gripper_frame(pts, torch.from_numpy(R[sel]).float(), torch.from_numpy(t[sel]).float())
            y = q[..., 1]
            ds = torch.from_numpy(d[sel]).float()[:, None]
            inside = ((q[..., 2].abs() < torch.from_numpy(h[sel] / 2).float()[:, None]) & (q[..., 0] > ds - fl)
                      & (q[..., 0] < ds) & (y.abs() <= torch.from_numpy(w[sel] / 2 + fw).float()[:, None]))
            lo[sel] = torch.where(inside, y, torch.full_like(y, np.inf)).min(dim=1).values.double().numpy()
            hi[sel] = torch.where(inside, y, torch.full_like(y, -np.inf)).max(dim=1).values.double().numpy()
        has = np.isfinite(lo)
        lo, hi = lo[has], hi[has]
        if center:
            idx = np.flatnonzero(has)
            g[idx, 13:16] += g[idx, ROT].reshape(-1, 3, 3)[:, :, 1] * (0.5 * (lo + hi))[:, None]
            need = hi - lo
        else:
            need = 2.0 * np.maximum(np.abs(lo), np.abs(hi))
        g[has, WIDTH] = np.minimum(MAX_WIDTH_M, need + 2.0 * clearance)
        return g

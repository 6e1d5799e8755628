"""A geometric parallel-jaw grasp sampler on point clouds, shared by the antipodal and oracle detectors.

For seed points on the object surfaces it tries hand orientations (approach
tilted from straight down, in-plane angles), finds the object slab the pads
would close on, sets the jaw width from that slab, rejects hands whose fingers
or palm would hit a cloud point or the table, and scores the rest by how
antipodal the two contact regions are. Everything is in the world frame
(metres); grasps follow the GraspNet convention (fingertips at x = depth).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from sbgrasp.grasp import GRASP_ARRAY_LEN, MAX_WIDTH_M, rotation_from_approach

PAD_LENGTH_M = 0.06
PAD_THICKNESS_M = 0.01
PAD_HALF_HEIGHT_M = 0.01
PALM_DEPTH_M = 0.08          # palm + housing behind the pads, along -x
PALM_HALF_WIDTH_M = 0.065
PALM_HALF_HEIGHT_M = 0.025


@dataclass(frozen=True)
class SamplerConfig:
    """Sampler settings (metres, radians).

    num_seeds: surface points tried; tilts_rad: approach tilts from straight down;
    num_angles: in-plane angles over pi; depths_m: fingertip depths (the deepest one that keeps
    the fingers clear of the table is used, down to min_depth_m); min_quality: the least
    cosine between a contact normal and the closing axis (0.8 ~ friction mu 0.75);
    unseen_contact_quality: assumed for a contact side the cloud does not show;
    width_margin_m: added to the slab width (the opening is capped at the gripper's maximum);
    min_width_margin_m: the least margin a slab must leave under that cap (None: width_margin_m,
    i.e. no capping); gap_m: a gap that splits two objects in a slab;
    max_collision_points: cloud points tolerated inside a finger (noise); min_slab_points:
    points needed between the pads; table_clearance_m: fingertips above the table.
    """

    num_seeds: int = 60
    tilts_rad: tuple = (0.0, 0.45)
    tilt_azimuths: int = 4
    num_angles: int = 8
    depths_m: tuple = (0.01, 0.02, 0.03, 0.04)
    min_depth_m: float = 0.004
    min_quality: float = 0.8
    contact_band_m: float = 0.004
    unseen_contact_quality: float = 0.8
    max_approach_facing: float = 0.8
    width_margin_m: float = 0.02
    min_width_margin_m: float | None = None
    gap_m: float = 0.008
    neighbourhood_m: float = 0.09
    max_collision_points: int = 1
    min_slab_points: int = 4
    table_clearance_m: float = 0.0015
    max_grasps: int = 100
    top_bias: float = 0.3


def _approaches(cfg: SamplerConfig) -> np.ndarray:
    dirs = [np.array([0.0, 0.0, -1.0])]
    for tilt in cfg.tilts_rad:
        if tilt <= 0:
            continue
        for k in range(cfg.tilt_azimuths):
            phi = 2 * np.pi * k / cfg.tilt_azimuths
            dirs.append(np.array([np.sin(tilt) * np.cos(phi), np.sin(tilt) * np.sin(phi), -np.cos(tilt)]))
    return np.stack(dirs)


def candidate_rotations(cfg: SamplerConfig) -> np.ndarray:
    """(M, 3, 3) hand rotations: every approach x every in-plane angle in [0, pi)."""
    rots = []
    for a in _approaches(cfg):
        angles = np.arange(cfg.num_angles) * np.pi / cfg.num_angles
        rots.append(rotation_from_approach(np.repeat(a[None], len(angles), 0), angles))
    return np.concatenate(rots)


def _finger_corners(width: float, depth: float) -> np.ndarray:
    """Corners (16, 3) of both finger boxes in the grasp frame."""
    xs = (depth - PAD_LENGTH_M, depth)
    out = []
    for side in (-1, 1):
        ys = (side * width / 2, side * (width / 2 + PAD_THICKNESS_M))
        for x in xs:
            for y in ys:
                for z in (-PAD_HALF_HEIGHT_M, PAD_HALF_HEIGHT_M):
                    out.append((x, y, z))
    return np.array(out)


def sample_grasps(points: np.ndarray, normals: np.ndarray, table_z: float, rng: np.random.Generator,
                  cfg: SamplerConfig = SamplerConfig(), seed_mask: np.ndarray | None = None,
                  object_ids: np.ndarray | None = None) -> np.ndarray:
    """Grasps (N, 17) in the world frame, score-sorted, from a cloud with outward normals.

    ``points``/``normals``: (P, 3) world frame, table removed; ``seed_mask``: points allowed as
    seeds (default all); ``object_ids``: per-point object id written into the grasps.
    """
    P = len(points)
    if P < cfg.min_slab_points:
        return np.zeros((0, GRASP_ARRAY_LEN))
    neighbours = _RadiusSearch(points)
    candidates = np.flatnonzero(seed_mask) if seed_mask is not None else np.arange(P)
    if len(candidates) == 0:
        return np.zeros((0, GRASP_ARRAY_LEN))
    # bias seeds toward the top surfaces (where a top-down hand arrives) but keep coverage
    zc = points[candidates, 2]
    w = 1.0 + cfg.top_bias * (zc - zc.min()) / max(1e-6, np.ptp(zc))
    n_seeds = min(cfg.num_seeds, len(candidates))
    seeds = rng.choice(candidates, size=n_seeds, replace=False, p=w / w.sum())
    rots = candidate_rotations(cfg)
    out = []
    for s in seeds:
        p = points[s]
        idx = neighbours(p, cfg.neighbourhood_m)
        Q = points[idx] - p
        NQ = normals[idx]
        local = Q @ rots          # (M, Pn, 3): coordinates in each hand frame
        nloc = NQ @ rots
        best = _evaluate_seed(local, nloc, rots, p, table_z, cfg)
        if best is not None:
            row = best[1]
            if object_ids is not None:
                row[16] = object_ids[s]
            out.append(row)
    if not out:
        return np.zeros((0, GRASP_ARRAY_LEN))
    arr = np.stack(out)
    arr = arr[np.argsort(-arr[:, 0], kind="stable")]
    return arr[: cfg.max_grasps]


class _RadiusSearch:
    """The indices of the cloud points within ``radius_m`` of a point (squared distance <= the
    squared radius, as SciPy's KD-tree decides it), in ascending order. The candidates come from
    Open3D's KD-tree when Open3D is loaded already (the antipodal detector loads it for its
    normals), else from SciPy's, so the sampler adds no import of its own; the same exact test on
    the candidates makes the two give the same indices, on which the hand evaluation depends."""

    def __init__(self, points: np.ndarray):
        self._points = np.asarray(points, dtype=np.float64)
        o3d = sys.modules.get("open3d")
        if o3d is not None:
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self._points))
            self._o3d, self._scipy = o3d.geometry.KDTreeFlann(cloud), None
        else:
            from scipy.spatial import cKDTree

            self._o3d, self._scipy = None, cKDTree(self._points)

    def __call__(self, point: np.ndarray, radius_m: float) -> np.ndarray:
        point = np.asarray(point, dtype=np.float64)
        wider = float(radius_m) * (1.0 + 1e-6)  # a superset, then the exact test below
        if self._scipy is not None:
            idx = np.asarray(self._scipy.query_ball_point(point, wider, return_sorted=True), dtype=np.int64)
        else:
            idx = np.sort(np.asarray(self._o3d.search_radius_vector_3d(point, wider)[1], dtype=np.int64))
        d = self._points[idx] - point
        d2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
        return idx[d2 <= float(radius_m) ** 2]


def _slab_runs(x, y, z, depth, cfg: SamplerConfig):
    """Per hand (rows of x, y, z: (M, P) hand-frame coordinates), the contiguous run of slab points
    around y = 0 for fingertip depth ``depth`` (scalar or (M,)): (y_lo, y_hi, count, valid, in_x)."""
    depth = np.broadcast_to(np.asarray(depth, dtype=np.float64), (x.shape[0],))[:, None]
    in_x = (x > depth - PAD_LENGTH_M) & (x < depth)
    slab = (np.abs(z) < PAD_HALF_HEIGHT_M) & in_x & (np.abs(y) < MAX_WIDTH_M / 2 + PAD_THICKNESS_M)
    ys = np.sort(np.where(slab, y, np.inf), axis=1)
    n = slab.sum(axis=1)
    with np.errstate(invalid="ignore"):  # inf - inf past the last slab point
        gap = np.diff(ys, axis=1) > cfg.gap_m
    seg = np.concatenate([np.zeros((len(ys), 1), dtype=np.int64), np.cumsum(gap, axis=1)], axis=1)
    # the segment of the first slab point at or beyond y = 0 (or the last one, if all are below)
    k0 = np.minimum((ys < -1e-9).sum(axis=1), np.maximum(n - 1, 0))
    seg0 = seg[np.arange(len(ys)), k0]
    member = (seg == seg0[:, None]) & np.isfinite(ys)
    y_lo = np.where(member, ys, np.inf).min(axis=1)
    y_hi = np.where(member, ys, -np.inf).max(axis=1)
    count = member.sum(axis=1)
    valid = (n >= cfg.min_slab_points) & (count >= cfg.min_slab_points) & (y_lo <= 2e-3) & (y_hi >= -2e-3)
    return y_lo, y_hi, count, valid, in_x


def _band_quality(values: np.ndarray, mask: np.ndarray, unseen: float) -> np.ndarray:
    """80th percentile of ``values`` over ``mask`` per row (``unseen`` where the mask is empty)."""
    v = np.where(mask, values, np.nan)
    has = mask.any(axis=1)
    out = np.full(len(v), unseen)
    if has.any():
        out[has] = np.nanpercentile(v[has], 80, axis=1)
    return np.clip(out, 0.0, 1.0)


def _evaluate_seed(local, nloc, rots, p, table_z, cfg: SamplerConfig):
    """Best (score, row) over all hand rotations at seed point ``p`` (vectorised), or None."""
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    M = len(rots)
    dmax = max(cfg.depths_m)
    y_lo, y_hi, count, valid, _ = _slab_runs(x, y, z, dmax, cfg)
    width = np.minimum(MAX_WIDTH_M, y_hi - y_lo + cfg.width_margin_m)
    # deepest fingertip depth keeping every finger corner above the table: corner z = p_z + c . R[2]
    a_z = rots[:, 2, 0]
    lateral = (np.abs(rots[:, 2, 1]) * (np.where(np.isfinite(width), width, 0.1) / 2 + PAD_THICKNESS_M)
               + np.abs(rots[:, 2, 2]) * PAD_HALF_HEIGHT_M)
    # for a downward approach (a_z < 0) the fingertip corners are lowest: p_z + d a_z - lateral
    slack = p[2] - lateral - table_z - cfg.table_clearance_m
    with np.errstate(divide="ignore", invalid="ignore"):
        d_table = np.where(a_z < -1e-6, slack / -a_z, np.where(slack >= 0, dmax, -1.0))
    best = None
    for scale in (1.0, 0.5):
        d = np.minimum(dmax, d_table) * scale
        ok = valid & (d >= cfg.min_depth_m)
        if not ok.any():
            continue
        y_lo, y_hi, count, v2, in_x = _slab_runs(x, y, z, np.where(ok, d, dmax), cfg)
        slab = y_hi - y_lo
        min_margin = cfg.width_margin_m if cfg.min_width_margin_m is None else cfg.min_width_margin_m
        ok &= v2 & (slab + min_margin <= MAX_WIDTH_M + 1e-9)
        w = np.minimum(MAX_WIDTH_M, slab + cfg.width_margin_m)
        if not ok.any():
            continue
        yc = 0.5 * (y_lo + y_hi)
        yr = y - np.where(ok, yc, 0.0)[:, None]
        wh = np.where(ok, w, 0.0)[:, None] / 2
        in_h = np.abs(z) < PAD_HALF_HEIGHT_M
        finger = in_h & in_x & (np.abs(yr) > wh - 1e-4) & (np.abs(yr) < wh + PAD_THICKNESS_M)
        dd = np.where(ok, d, dmax)[:, None]
        palm = ((x <= dd - PAD_LENGTH_M) & (x > dd - PAD_LENGTH_M - PALM_DEPTH_M)
                & (np.abs(yr) < PALM_HALF_WIDTH_M) & (np.abs(z) < PALM_HALF_HEIGHT_M))
        ok &= (finger.sum(axis=1) <= cfg.max_collision_points) & (palm.sum(axis=1) <= cfg.max_collision_points)
        if not ok.any():
            continue
        member = (in_h & in_x & (y >= y_lo[:, None] - 1e-6) & (y <= y_hi[:, None] + 1e-6)
                  & (np.abs(nloc[..., 0]) < cfg.max_approach_facing))
        lo_side = member & (y < y_lo[:, None] + cfg.contact_band_m)
        hi_side = member & (y > y_hi[:, None] - cfg.contact_band_m)
        idx = np.flatnonzero(ok)
        q_lo = _band_quality(-nloc[idx, :, 1], lo_side[idx], cfg.unseen_contact_quality)
        q_hi = _band_quality(nloc[idx, :, 1], hi_side[idx], cfg.unseen_contact_quality)
        quality = np.minimum(q_lo, q_hi)
        keep = quality >= cfg.min_quality
        if not keep.any():
            continue
        idx, quality = idx[keep], quality[keep]
        upright = -rots[idx, 2, 0]
        score = quality * (0.6 + 0.4 * upright) * (0.7 + 0.3 * np.minimum(1.0, d[idx] / 0.02))
        for j in np.argsort(-score):
            m = idx[j]
            R = rots[m]
            t = p + R[:, 1] * yc[m]
            if (_finger_corners(w[m], d[m]) @ R.T + t)[:, 2].min() < table_z + cfg.table_clearance_m - 1e-6:
                continue
            row = np.zeros(GRASP_ARRAY_LEN)
            row[0], row[1], row[2], row[3] = score[j], w[m], 0.02, d[m]
            row[4:13] = R.reshape(9)
            row[13:16] = t
            row[16] = -1
            best = (float(score[j]), row)
            break
        if best is not None:
            return best
    return best

"""A geometric parallel-jaw grasp sampler on point clouds, shared by the antipodal and oracle detectors.

For seed points on the object surfaces it tries hand orientations (approach
tilted from straight down, in-plane angles), finds the object slab the pads
would close on, sets the jaw width from that slab, rejects hands whose fingers
or palm would hit a cloud point or the table, and scores the rest by how
antipodal the two contact regions are. Everything is in the world frame
(metres); grasps follow the GraspNet convention (fingertips at x = depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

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
    width_margin_m: added to the slab width; gap_m: a gap that splits two objects in a slab;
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
    gap_m: float = 0.008
    neighbourhood_m: float = 0.09
    max_collision_points: int = 1
    min_slab_points: int = 4
    table_clearance_m: float = 0.003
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
    tree = cKDTree(points)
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
        idx = tree.query_ball_point(p, cfg.neighbourhood_m)
        Q = points[idx] - p
        NQ = normals[idx]
        local = np.einsum("pk,mkj->mpj", Q, rots)          # (M, Pn, 3) coordinates in each hand frame
        nloc = np.einsum("pk,mkj->mpj", NQ, rots)
        best = None
        for m in range(len(rots)):
            g = _evaluate_hand(local[m], nloc[m], rots[m], p, table_z, cfg)
            if g is not None and (best is None or g[0] > best[0]):
                best = g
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


def _slab_run(x, y, in_height, depth, cfg: SamplerConfig):
    """(y_lo, y_hi, count) of the contiguous run of slab points around y = 0, or None."""
    in_x = (x > depth - PAD_LENGTH_M) & (x < depth)
    slab = in_height & in_x & (np.abs(y) < MAX_WIDTH_M / 2 + PAD_THICKNESS_M)
    ys = np.sort(y[slab])
    if len(ys) < cfg.min_slab_points:
        return None
    gaps = np.flatnonzero(np.diff(ys) > cfg.gap_m)
    starts = np.concatenate([[0], gaps + 1])
    ends = np.concatenate([gaps, [len(ys) - 1]])
    k = min(int(np.searchsorted(ys[ends], -1e-9)), len(starts) - 1)
    y_lo, y_hi = ys[starts[k]], ys[ends[k]]
    if not (y_lo <= 2e-3 and y_hi >= -2e-3):
        return None
    return y_lo, y_hi, ends[k] - starts[k] + 1, in_x


def _evaluate_hand(local, nloc, R, p, table_z, cfg: SamplerConfig):
    """Best grasp (score, row) for hand rotation R at seed p, or None."""
    x, y, z = local[:, 0], local[:, 1], local[:, 2]
    in_height = np.abs(z) < PAD_HALF_HEIGHT_M
    depth = max(cfg.depths_m)
    run = _slab_run(x, y, in_height, depth, cfg)
    if run is None:
        return None
    width = min(MAX_WIDTH_M, run[1] - run[0] + cfg.width_margin_m)
    # deepest fingertip depth that keeps every finger corner above the table
    corners0 = _finger_corners(width, 0.0) @ R.T
    a_z = R[2, 0]
    lowest0 = corners0[:, 2].min() + p[2]
    if a_z < -1e-6:
        depth = min(depth, (lowest0 - table_z - cfg.table_clearance_m) / -a_z)
    elif lowest0 < table_z + cfg.table_clearance_m:
        return None
    for d in (depth, 0.5 * depth):
        if d < cfg.min_depth_m:
            return None
        run = _slab_run(x, y, in_height, d, cfg)
        if run is None:
            continue
        y_lo, y_hi, count, in_x = run
        width = run[1] - run[0] + cfg.width_margin_m
        if width > MAX_WIDTH_M or count < cfg.min_slab_points:
            continue
        yc = 0.5 * (y_lo + y_hi)
        yr = y - yc
        finger = in_height & in_x & (np.abs(yr) > width / 2 - 1e-4) & (np.abs(yr) < width / 2 + PAD_THICKNESS_M)
        palm = ((x <= d - PAD_LENGTH_M) & (x > d - PAD_LENGTH_M - PALM_DEPTH_M)
                & (np.abs(yr) < PALM_HALF_WIDTH_M) & (np.abs(z) < PALM_HALF_HEIGHT_M))
        if finger.sum() > cfg.max_collision_points or palm.sum() > cfg.max_collision_points:
            continue
        t = p + R[:, 1] * yc
        if (_finger_corners(width, d) @ R.T + t)[:, 2].min() < table_z + cfg.table_clearance_m - 1e-6:
            continue
        # antipodal quality: contact normals at the two slab ends facing out along -y and +y
        # contacts are side-facing surface: points whose normal faces the approach (top faces) are not
        member = (in_height & in_x & (y >= y_lo - 1e-6) & (y <= y_hi + 1e-6)
                  & (np.abs(nloc[:, 0]) < cfg.max_approach_facing))
        lo_side = member & (y < y_lo + cfg.contact_band_m)
        hi_side = member & (y > y_hi - cfg.contact_band_m)
        # the best-aligned normals of each contact band (edges of the faces at the band are ignored)
        q_lo = (float(np.clip(np.percentile(-nloc[lo_side, 1], 80), 0, 1)) if lo_side.any()
                else cfg.unseen_contact_quality)
        q_hi = (float(np.clip(np.percentile(nloc[hi_side, 1], 80), 0, 1)) if hi_side.any()
                else cfg.unseen_contact_quality)
        quality = min(q_lo, q_hi)
        if quality < cfg.min_quality:
            return None
        upright = float(-R[2, 0])   # 1 for straight down
        score = quality * (0.6 + 0.4 * upright) * (0.7 + 0.3 * min(1.0, d / 0.02))
        row = np.zeros(GRASP_ARRAY_LEN)
        row[0], row[1], row[2], row[3] = score, width, 0.02, d
        row[4:13] = R.reshape(9)
        row[13:16] = t
        row[16] = -1
        return score, row
    return None

"""A depth image of boxes on a table by ray casting (numpy only): synthetic observations for tests,
benchmarks and detector servers, without a simulator.

Frames: boxes and the table plane in the world frame (metres); the camera pose ``T_world_cam`` in
the OpenCV convention (z forward, y down), as everywhere in sbgrasp.
"""

from __future__ import annotations

import numpy as np


def raycast_boxes(K: np.ndarray, width: int, height: int, T_world_cam: np.ndarray, boxes,
                  table_z_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(depth, ids)`` of axis-aligned ``boxes`` (``[(centre_xyz, half_extent_xyz), ...]``, metres,
    world frame) standing on the table plane ``z = table_z_m``, seen through pinhole ``K`` (3 x 3)
    at ``width`` x ``height`` pixels. ``depth``: float32 distance along each pixel's ray scaled to
    the optical axis (metres; 0 where nothing is hit); ``ids``: int32, -1 nothing, 0 the table,
    ``i + 1`` box ``i``."""
    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(T_world_cam, dtype=np.float64)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1) @ T[:3, :3].T
    o = T[:3, 3]
    ids = np.full((height, width), -1, dtype=np.int32)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d[..., 2] < 0, (table_z_m - o[2]) / d[..., 2], np.inf)
        ids[np.isfinite(t)] = 0
        for i, (c, h) in enumerate(boxes):
            c, h = np.asarray(c, dtype=np.float64), np.asarray(h, dtype=np.float64)
            t1, t2 = (c - h - o) / d, (c + h - o) / d
            tn = np.nanmax(np.minimum(t1, t2), axis=-1)
            tf = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (tn <= tf) & (tn > 0) & (tn < t)
            t = np.where(hit, tn, t)
            ids[hit] = i + 1
    depth = np.where(np.isfinite(t), t, 0.0).astype(np.float32)
    return depth, ids

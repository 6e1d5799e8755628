"""4x4 rigid transforms as plain float64 arrays: ``T_a_b`` maps frame-b points to frame a."""

from __future__ import annotations

import numpy as np


def invert_transform(T: np.ndarray) -> np.ndarray:
    """``T_b_a`` from ``T_a_b`` (rotation transposed; no general matrix inverse)."""
    T = np.asarray(T, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ t
    return Ti


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points in frame b -> frame a, for ``T = T_a_b``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    T = np.asarray(T, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]

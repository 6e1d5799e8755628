"""Inverse kinematics for the Diana-7: damped least squares with limit clamping and random restarts.

Pure numpy on the MDH model of :mod:`sbgrasp.robot.diana7` (no simulator calls),
so it is fast, deterministic under a seed and testable on its own. Poses are
4x4 transforms of the tool frame in the robot base frame (metres, radians).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sbgrasp.robot import diana7

# home: the tcp pointing straight down above the workspace centre; the first IK seed
DEFAULT_SEED = np.array([0.0, -0.3138, 0.0, 2.3015, 0.0, -1.1539, 0.0])  # tcp at (0.45, 0, 0.35), approach down


@dataclass(frozen=True)
class IKConfig:
    """Settings of the solver. Tolerances: position in metres, rotation in radians."""

    pos_tol_m: float = 1e-4
    rot_tol_rad: float = 1e-3
    max_iters: int = 150
    restarts: int = 40
    damping: float = 0.05
    max_step_rad: float = 0.3
    limit_margin_rad: float = 1e-3
    stall_iters: int = 15


@dataclass
class IKResult:
    success: bool
    q: np.ndarray
    pos_err_m: float
    rot_err_rad: float
    iterations: int
    attempts: int


def pose_error(T: np.ndarray, T_target: np.ndarray) -> np.ndarray:
    """6-vector [dp; dtheta] that moves ``T`` toward ``T_target`` (base frame)."""
    dp = T_target[:3, 3] - T[:3, 3]
    R_err = T_target[:3, :3] @ T[:3, :3].T
    cos = np.clip((np.trace(R_err) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    v = np.array([R_err[2, 1] - R_err[1, 2], R_err[0, 2] - R_err[2, 0], R_err[1, 0] - R_err[0, 1]])
    if angle < 1e-9:
        w = 0.5 * v
    elif np.pi - angle < 1e-4:
        # near pi: axis from the symmetric part
        M = (R_err + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(M), 0.0, None))
        k = int(np.argmax(axis))
        axis = M[:, k] / max(axis[k], 1e-12)
        axis /= np.linalg.norm(axis)
        w = axis * angle
    else:
        w = v * (angle / (2.0 * np.sin(angle)))
    return np.concatenate([dp, w])


def _solve_from(q0, T_target, T_flange_tool, cfg: IKConfig, lower, upper):
    q = np.clip(np.asarray(q0, dtype=np.float64), lower, upper)
    lam2 = cfg.damping**2
    best_cost, best_it = np.inf, 0
    for it in range(1, cfg.max_iters + 1):
        J, T = diana7.jacobian(q, T_flange_tool)
        e = pose_error(T, T_target)
        pe, re = np.linalg.norm(e[:3]), np.linalg.norm(e[3:])
        if pe < cfg.pos_tol_m and re < cfg.rot_tol_rad:
            return True, q, pe, re, it
        cost = pe + 0.2 * re
        if cost < 0.99 * best_cost:
            best_cost, best_it = cost, it
        elif it - best_it >= cfg.stall_iters:
            return False, q, pe, re, it  # stuck (usually against a joint limit): restart elsewhere
        # weight rotation so a 1 rad error counts like 0.2 m
        W = np.array([1.0, 1.0, 1.0, 0.2, 0.2, 0.2])
        Jw = J * W[:, None]
        ew = e * W
        dq = Jw.T @ np.linalg.solve(Jw @ Jw.T + lam2 * np.eye(6), ew)
        step = np.abs(dq).max()
        if step > cfg.max_step_rad:
            dq *= cfg.max_step_rad / step
        q = np.clip(q + dq, lower, upper)
    J, T = diana7.jacobian(q, T_flange_tool)
    e = pose_error(T, T_target)
    pe, re = np.linalg.norm(e[:3]), np.linalg.norm(e[3:])
    return (pe < cfg.pos_tol_m and re < cfg.rot_tol_rad), q, pe, re, cfg.max_iters


SHOULDER_M = np.array([0.0, 0.0, -diana7.MDH[0, 2]])    # joint 2 origin in the base frame
MAX_SHOULDER_WRIST_M = 0.9235                            # max |joint 6 origin - joint 2 origin| (0.9232 by FK)


def beyond_reach(T_flange: np.ndarray) -> bool:
    """A quick necessary test: True when no joint vector can put the flange at ``T_flange``.

    The wrist centre (joint 6 origin) lies on a circle of radius a6 = 0.087 m around the
    flange z axis, |d7| = 0.1169 m back from the flange; it must stay within the
    shoulder-wrist reach.
    """
    z7 = T_flange[:3, 2]
    c = T_flange[:3, 3] - diana7.MDH[6, 2] * z7
    v = SHOULDER_M - c
    h = float(v @ z7)
    r = float(np.linalg.norm(v - h * z7))
    return float(np.hypot(h, r - abs(diana7.MDH[6, 1]))) > MAX_SHOULDER_WRIST_M


def solve_ik(
    T_target: np.ndarray,
    seeds: list[np.ndarray] | None = None,
    *,
    T_flange_tool: np.ndarray = diana7.T_FLANGE_TCP,
    config: IKConfig = IKConfig(),
    rng: np.random.Generator | None = None,
) -> IKResult:
    """Joint vector putting the tool at ``T_target`` (base frame), within the joint limits.

    Tries the given seeds, then the home posture turned toward the target and
    :data:`DEFAULT_SEED`, and then ``config.restarts``
    random joint vectors drawn from ``rng`` (default seed 0, so calls are repeatable).
    Returns the first solution found; ``success`` is False only when every start failed.
    """
    lower = diana7.JOINT_LOWER + config.limit_margin_rad
    upper = diana7.JOINT_UPPER - config.limit_margin_rad
    T_target = np.asarray(T_target, dtype=np.float64)
    if beyond_reach(T_target @ np.linalg.inv(T_flange_tool)):
        return IKResult(False, DEFAULT_SEED.copy(), np.inf, np.inf, 0, 0)
    rng = rng if rng is not None else np.random.default_rng(0)
    starts = list(seeds) if seeds else []
    starts += [home_toward(T_target), DEFAULT_SEED]
    best = None
    total_iters = 0
    for k in range(len(starts) + config.restarts):
        q0 = starts[k] if k < len(starts) else rng.uniform(lower, upper)
        ok, q, pe, re, it = _solve_from(q0, np.asarray(T_target, float), T_flange_tool, config, lower, upper)
        total_iters += it
        if ok:
            return IKResult(True, q, pe, re, total_iters, k + 1)
        if best is None or pe + 0.2 * re < best[2] + 0.2 * best[3]:
            best = (ok, q, pe, re)
    return IKResult(False, best[1], best[2], best[3], total_iters, len(starts) + config.restarts)


def home_toward(T_target: np.ndarray) -> np.ndarray:
    """The home posture with the base joint turned toward the target's xy position."""
    q = DEFAULT_SEED.copy()
    x, y = float(T_target[0, 3]), float(T_target[1, 3])
    if np.hypot(x, y) > 1e-6:
        q[0] = np.clip(np.arctan2(y, x), diana7.JOINT_LOWER[0], diana7.JOINT_UPPER[0])
    return q


def wrap_to_seed(q: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Shift each joint by multiples of 2 pi toward ``seed`` where the limits allow (shorter motions)."""
    q = np.array(q, dtype=np.float64)
    for i in range(len(q)):
        for shift in (-2 * np.pi, 2 * np.pi):
            cand = q[i] + shift
            if diana7.JOINT_LOWER[i] <= cand <= diana7.JOINT_UPPER[i] and abs(cand - seed[i]) < abs(q[i] - seed[i]):
                q[i] = cand
    return q

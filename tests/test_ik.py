"""Inverse kinematics: success on known-reachable poses, limits respected, unreachable detected."""

import numpy as np

from sbgrasp.robot import diana7
from sbgrasp.sim.ik import solve_ik


def test_reachable_poses_from_random_joints():
    rng = np.random.default_rng(2024)
    n, ok = 400, 0
    for k in range(n):
        q = rng.uniform(diana7.JOINT_LOWER, diana7.JOINT_UPPER)
        res = solve_ik(diana7.tcp_pose(q), rng=np.random.default_rng(k))
        if res.success:
            ok += 1
            assert np.all(res.q >= diana7.JOINT_LOWER) and np.all(res.q <= diana7.JOINT_UPPER)
            T = diana7.tcp_pose(res.q)
            assert np.linalg.norm(T[:3, 3] - diana7.tcp_pose(q)[:3, 3]) < 2e-4
    assert ok / n >= 0.995, f"IK solved only {ok}/{n} reachable poses"


def test_top_down_workspace_fully_reachable():
    x = np.array([0, 0, -1.0])
    y = np.array([0, 1.0, 0])
    R = np.stack([x, y, np.cross(x, y)], 1)
    for px in np.linspace(0.2, 0.9, 6):
        for py in (-0.3, 0.0, 0.3):
            for pz in (0.02, 0.25):
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = R, (px, py, pz)
                assert solve_ik(T).success, (px, py, pz)


def test_out_of_reach_fails():
    T = np.eye(4)
    T[:3, 3] = (1.6, 0.0, 0.2)
    res = solve_ik(T)
    assert not res.success


def test_reach_precheck_never_rejects_reachable():
    from sbgrasp.sim.ik import beyond_reach

    rng = np.random.default_rng(5)
    for _ in range(3000):
        q = rng.uniform(diana7.JOINT_LOWER, diana7.JOINT_UPPER)
        assert not beyond_reach(diana7.flange_pose(q))
    T = np.eye(4)
    T[:3, 3] = (1.5, 0, 0.3)
    assert beyond_reach(T)

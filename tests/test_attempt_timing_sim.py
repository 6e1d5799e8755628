"""Simulated time per attempt: the phases add up, and the settings that take out time deciding
nothing (the hold that ends at rest, the object taken out over the bin, sleeping objects; the
option of no dwell between waypoints) keep what they must keep."""

import dataclasses

import numpy as np
import pytest

from sbgrasp.assets.primitives import primitive_catalogue
from sbgrasp.envs.grasp_env import ClutterGraspEnv, IsolatedGraspEnv
from sbgrasp.sim.attempt import SIM_PHASES, AttemptConfig
from sbgrasp.sim.cell import CellConfig, default_physics
from sbgrasp.sim.world import PhysicsConfig, World

LEGACY = AttemptConfig(**AttemptConfig.LEGACY_TIMING)


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory):
    return primitive_catalogue(tmp_path_factory.mktemp("primitives"))


def _cell_config(attempt: AttemptConfig, sleep: float = 0.0) -> CellConfig:
    return dataclasses.replace(CellConfig(), attempt=attempt,
                               physics=dataclasses.replace(default_physics(), sleep_threshold=sleep))


def _top_down(genv, name: str, width: float, below_top_m: float, depth_m: float):
    """A top-down grasp (world frame) closing along world y over the object's bounding box centre."""
    obj = next(o for o in genv.scene.objects if o.name == name)
    lo, hi = genv.cell.world.pb.getAABB(obj.body_id)
    p = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] - below_top_m]
    return np.array([*p, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, width, depth_m])


def _isolated_attempt(catalogue, attempt: AttemptConfig, seed: int = 5):
    env = IsolatedGraspEnv(catalogue=catalogue, objects=["cube17"], action_frame="world", noise="none",
                           cell_config=_cell_config(attempt))
    try:
        env.reset(seed=seed)
        env.step(_top_down(env, "cube17", width=0.06, below_top_m=0.004, depth_m=0.008))
        return env.grasp_cell.last_result
    finally:
        env.close()


def test_phases_add_up_to_the_attempt_and_name_only_known_phases(catalogue):
    for cfg in (AttemptConfig(), LEGACY):
        r = _isolated_attempt(catalogue, cfg)
        assert r.outcome == "success"
        assert set(r.sim_phases_s) <= set(SIM_PHASES) and "other" not in r.sim_phases_s
        assert {"to_pregrasp", "open", "approach", "close", "hold_grip", "lift", "hold"} <= set(r.sim_phases_s)
        assert sum(r.sim_phases_s.values()) == pytest.approx(r.sim_time_s, abs=1e-7)  # phases rounded to 1 ns


def test_the_hold_that_ends_at_rest_decides_the_same_and_is_shorter(catalogue):
    """Everything before the hold is the same computation; the early end changes no outcome."""
    full = _isolated_attempt(catalogue, dataclasses.replace(LEGACY, hold_rest_s=0.0))
    early = _isolated_attempt(catalogue, dataclasses.replace(LEGACY, hold_rest_s=0.1))
    assert early.outcome == full.outcome == "success" and early.lifted_object == full.lifted_object
    for phase in ("to_pregrasp", "open", "approach", "close", "hold_grip", "lift"):
        assert early.sim_phases_s[phase] == full.sim_phases_s[phase]
    assert full.sim_phases_s["hold"] == pytest.approx(LEGACY.hold_after_lift_s, abs=1e-6)
    assert 0.1 <= early.sim_phases_s["hold"] < 0.5 * full.sim_phases_s["hold"]


def test_waypoints_without_the_dwell_save_one_dwell_per_inner_waypoint(catalogue):
    dwell = CellConfig().arm.settle_time_s
    a = _isolated_attempt(catalogue, dataclasses.replace(LEGACY, waypoint_settle=True))
    b = _isolated_attempt(catalogue, dataclasses.replace(LEGACY, waypoint_settle=False))
    inner = LEGACY.approach_waypoints - 1  # the last approach waypoint keeps its dwell
    assert a.sim_phases_s["approach"] - b.sim_phases_s["approach"] == pytest.approx(inner * dwell, abs=0.01)
    assert a.sim_phases_s["lift"] - b.sim_phases_s["lift"] == pytest.approx(2 * dwell, abs=0.01)
    assert a.sim_phases_s["to_pregrasp"] == b.sim_phases_s["to_pregrasp"]


def _clutter_success(catalogue, release: str):
    env = ClutterGraspEnv(catalogue=catalogue, objects=["block", "cube17"], num_objects=2, layout="packed",
                          action_frame="world", noise="none",
                          cell_config=_cell_config(dataclasses.replace(LEGACY, bin_release=release)))
    try:
        env.reset(seed=11)
        other = next(o for o in env.scene.objects if o.name == "cube17").body_id
        before = env.cell.world.body_pose(other)[0]
        _, _, _, _, info = env.step(_top_down(env, "block", width=0.08, below_top_m=0.0, depth_m=0.02))
        cell = env.grasp_cell
        moved = float(np.linalg.norm(env.cell.world.body_pose(other)[0] - before))
        arm_at_home = float(np.max(np.abs(env.cell.arm.joint_positions() - env.cell.q_home)))
        return info, cell.last_result, [o.name for o in env.scene.objects], moved, arm_at_home
    finally:
        env.close()


def test_taking_the_object_out_over_the_bin_keeps_the_outcome_and_the_scene(catalogue):
    info_open, res_open, left_open, moved_open, home_open = _clutter_success(catalogue, "open")
    info_rm, res_rm, left_rm, moved_rm, home_rm = _clutter_success(catalogue, "remove")
    assert info_open["outcome"] == info_rm["outcome"] == "success"
    assert info_open["lifted_object"] == info_rm["lifted_object"] == "block"
    assert left_open == left_rm == ["cube17"]
    assert moved_open < 1e-3 and moved_rm < 1e-3 and abs(moved_open - moved_rm) < 1e-3
    assert home_open < 0.05 and home_rm < 0.05  # the bin posture is the home posture
    for phase in ("to_pregrasp", "approach", "close", "hold", "transport"):
        assert res_rm.sim_phases_s[phase] == res_open.sim_phases_s[phase]
    assert "release" in res_open.sim_phases_s and "release" not in res_rm.sim_phases_s
    assert res_open.sim_time_s - res_rm.sim_time_s >= 0.3  # the opening, the wait and the second move home


def test_results_files_without_the_timing_settings_read_as_they_ran():
    old = {k: v for k, v in AttemptConfig().to_dict().items() if k not in AttemptConfig.LEGACY_TIMING}
    cfg = AttemptConfig.from_dict(old)
    assert (cfg.waypoint_settle, cfg.hold_rest_s, cfg.bin_release) == (True, 0.0, "open")
    assert AttemptConfig.from_dict(AttemptConfig().to_dict()) == AttemptConfig()
    assert PhysicsConfig().sleep_threshold == 0.0 and default_physics().sleep_threshold > 0
    with pytest.raises(ValueError, match="bin_release"):
        AttemptConfig(bin_release="drop")
    with pytest.raises(ValueError, match="hold_rest_s"):
        AttemptConfig(hold_rest_s=-1.0)


def _box_world(sleep: float):
    world = World(PhysicsConfig(dt_s=1 / 240, solver_iterations=50, sleep_threshold=sleep))
    pb = world.pb
    plane = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[1, 1, 0.01])
    pb.createMultiBody(0, plane, -1, [0, 0, -0.01])
    box = pb.createMultiBody(0.2, pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.03] * 3), -1, [0, 0, 0.03])
    world.allow_sleep([box])
    world.step(int(3.0 * 240))  # at rest for longer than PyBullet's 2 s timeout
    return world, box


@pytest.mark.parametrize("sleep", [0.0, 0.05])
def test_a_resting_object_sleeps_only_when_allowed_and_wakes_when_hit(sleep):
    world, box = _box_world(sleep)
    pb = world.pb
    try:
        z0 = world.body_pose(box)[0][2]
        pb.setGravity(0, 0, 9.81)  # a sleeping body feels nothing until something wakes it
        world.step(60)
        rose = world.body_pose(box)[0][2] - z0
        assert (rose < 1e-6) if sleep > 0 else (rose > 0.01)
        pb.setGravity(0, 0, -9.81)
        world.step(240)
        x0 = world.body_pose(box)[0][0]
        ball = pb.createMultiBody(1.0, pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.02), -1, [-0.2, 0, 0.03])
        pb.resetBaseVelocity(ball, [2.0, 0, 0])
        world.step(120)
        assert world.body_pose(box)[0][0] - x0 > 0.005  # the hit woke it (a sleeping body would not move)
    finally:
        world.close()


def test_objects_sleep_from_the_first_attempt_only(catalogue):
    """The scene build is the same with and without sleeping: a seed keeps its scene."""
    poses = []
    for sleep in (0.0, 0.05):
        env = ClutterGraspEnv(catalogue=catalogue, objects=["block", "cube17", "can"], num_objects=3, layout="pile",
                              action_frame="world", noise="none", cell_config=_cell_config(AttemptConfig(), sleep))
        try:
            env.reset(seed=5)
            poses.append([env.cell.world.body_pose(o.body_id)[0].tolist() for o in env.scene.objects])
        finally:
            env.close()
    assert poses[0] == poses[1]

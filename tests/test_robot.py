"""The Diana-7 + gripper URDF against the modified-DH table, gripper stroke, holding under gravity."""

import numpy as np
import pytest

from sbgrasp import paths
from sbgrasp.robot import diana7
from sbgrasp.sim.arm import Arm
from sbgrasp.sim.gripper import Gripper, GripperConfig
from sbgrasp.sim.world import World, pose_matrix


@pytest.fixture()
def robot():
    world = World()
    rid = world.load_urdf(paths.robots_dir() / "diana7_gripper.urdf", fixed_base=True)
    arm = Arm(world, rid)
    yield world, rid, arm
    world.close()


def _rot_err(Ra, Rb):
    dR = Ra.T @ Rb
    return float(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))


def test_mdh_check_pose():
    T = diana7.flange_pose(np.zeros(7))
    np.testing.assert_allclose(T[:3, 3], [-0.087, 0.0, 1.3165], atol=1e-9)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-9)


def test_reach_figures():
    # shoulder (joint 2 origin) to wrist (joint 6 origin) at most about 0.923 m
    rng = np.random.default_rng(0)
    dmax = 0
    for _ in range(2000):
        F = diana7.forward_kinematics_all(rng.uniform(diana7.JOINT_LOWER, diana7.JOINT_UPPER))
        dmax = max(dmax, np.linalg.norm(F[5][:3, 3] - F[1][:3, 3]))
    assert 0.90 < dmax < 0.93


def test_urdf_matches_mdh(robot):
    world, rid, arm = robot
    pb = world.pb
    rng = np.random.default_rng(42)
    names = [pb.getJointInfo(rid, j)[1].decode() for j in arm.joint_indices]
    assert names == list(diana7.JOINT_NAMES)
    for j, lo, hi, v, f in zip(arm.joint_indices, diana7.JOINT_LOWER, diana7.JOINT_UPPER,
                               diana7.JOINT_MAX_VEL, diana7.JOINT_EFFORT):
        info = pb.getJointInfo(rid, j)
        assert info[8] == pytest.approx(lo) and info[9] == pytest.approx(hi)
        assert info[10] == pytest.approx(f) and info[11] == pytest.approx(v)
    for _ in range(200):
        q = rng.uniform(diana7.JOINT_LOWER, diana7.JOINT_UPPER)
        for j, qi in zip(arm.joint_indices, q):
            pb.resetJointState(rid, j, qi)
        for link, T_ref in (("flange", diana7.flange_pose(q)), ("tcp", diana7.tcp_pose(q))):
            s = pb.getLinkState(rid, arm.link_index[link], computeForwardKinematics=1)
            T = pose_matrix(s[4], s[5], pb)
            assert np.abs(T[:3, 3] - T_ref[:3, 3]).max() < 1e-5
            assert _rot_err(T[:3, :3], T_ref[:3, :3]) < 1e-5


def test_link_masses(robot):
    world, rid, arm = robot
    for j, m in zip(arm.joint_indices, diana7.LINK_MASS):
        assert world.pb.getDynamicsInfo(rid, j)[0] == pytest.approx(m)


def test_tcp_is_grasp_frame(robot):
    """tcp x axis = the flange's outward direction (-z), 0.15 m past the flange."""
    q = np.array([0.3, -0.4, 0.2, 1.8, -0.1, -1.0, 0.5])
    F, T = diana7.flange_pose(q), diana7.tcp_pose(q)
    np.testing.assert_allclose(T[:3, 0], -F[:3, 2], atol=1e-12)
    assert np.linalg.norm(T[:3, 3] - F[:3, 3]) == pytest.approx(diana7.TCP_FROM_FLANGE_M)
    # a grasp with depth d places the fingertips d past the grasp point
    R, t = T[:3, :3], np.array([0.5, 0.0, 0.1])
    for d in diana7.TCP_DEPTH_M, 0.01, 0.04:
        Tt = diana7.tcp_target_from_grasp(R, t, d)
        fingertip = Tt[:3, 3] + diana7.TCP_DEPTH_M * R[:, 0]
        np.testing.assert_allclose(fingertip, t + d * R[:, 0], atol=1e-12)


def test_gripper_full_stroke(robot):
    world, rid, arm = robot
    arm.reset_joints(np.array([0.0, -0.3138, 0.0, 2.3015, 0.0, -1.1539, 0.0]))
    g = Gripper(world, rid, arm.link_index)
    g.reset_open(0.0)
    for target in (0.10, 0.05, 0.02, 0.08):
        g.open_to(target, max_time_s=1.0)
        assert g.opening() == pytest.approx(target, abs=1e-3)
    g.close(max_time_s=1.5)
    assert g.opening() < 1e-3
    a, b = world.pb.getJointStates(rid, [g.left, g.right])
    assert abs(a[0] - b[0]) < 1e-3  # the gear keeps the jaws centred


def test_gripper_contact_force_ramps_to_the_grip_force(robot):
    world, rid, arm = robot
    arm.reset_joints(np.array([0.0, -0.3138, 0.0, 2.3015, 0.0, -1.1539, 0.0]))
    cfg = GripperConfig(grip_force_n=80.0, contact_force_n=10.0, force_ramp_s=0.1)
    g = Gripper(world, rid, arm.link_index, cfg)
    g.reset_open(0.06)
    forces = []
    command = g.command_close
    g.command_close = lambda force_n=None: (forces.append(force_n), command(force_n))
    used = g.close(max_time_s=1.5)
    assert forces[0] == pytest.approx(10.0) and forces[-1] == pytest.approx(80.0)
    assert all(b >= a for a, b in zip(forces, forces[1:])) and len(forces) > 2  # a ramp, not a jump
    assert g.opening() < 1e-3 and used >= cfg.force_ramp_s
    plain = Gripper(world, rid, arm.link_index, GripperConfig(grip_force_n=80.0))
    plain.reset_open(0.06)
    seen = []
    command2 = plain.command_close
    plain.command_close = lambda force_n=None: (seen.append(force_n), command2(force_n))
    plain.close(max_time_s=1.5)
    assert seen == [80.0]  # without a contact force: the grip force from the start, no ramp


def test_arm_holds_pose_under_gravity(robot):
    world, rid, arm = robot
    q = np.array([0.2, -0.5, 0.1, 2.0, 0.1, -1.0, 0.3])
    arm.reset_joints(q)
    world.step(world.steps_for(2.0))
    assert arm.tracking_error(q) < 2e-3
    T = arm.tcp_pose_world()
    np.testing.assert_allclose(T[:3, 3], diana7.tcp_pose(q)[:3, 3], atol=2e-3)


def test_move_respects_velocity_limits(robot):
    world, rid, arm = robot
    q0 = np.array([0.0, -0.3, 0.0, 2.3, 0.0, -1.15, 0.0])
    q1 = q0 + np.array([1.0, 0.4, -0.5, -0.6, 0.8, 0.5, 1.5])
    arm.reset_joints(q0)
    dur = arm.move_duration(q0, q1)
    peak = np.zeros(7)

    def watch():
        v = np.array([s[1] for s in world.pb.getJointStates(rid, arm.joint_indices)])
        peak[:] = np.maximum(peak, np.abs(v))
        return False

    done, t = arm.move_to(q1, on_step=watch, check_every=1)
    assert done and t >= dur
    assert arm.tracking_error(q1) < 0.01
    assert np.all(peak <= diana7.JOINT_MAX_VEL * 1.1)

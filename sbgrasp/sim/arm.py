"""The Diana-7 in the simulator: joint control, joint-space trajectories, contact monitoring.

Trajectories run at the joint velocity limits (scaled by ``speed_scale``) with a
smooth (quintic) time law, tracked by stiff position control every physics step;
the arm is never teleported during an attempt. Poses are in the world frame;
the robot base sits at ``base_position_m`` with identity orientation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from sbgrasp.robot import diana7
from sbgrasp.sim import ik
from sbgrasp.sim.world import World, pose_matrix


@dataclass(frozen=True)
class ArmConfig:
    """Motion settings: speed_scale of the joint velocity limits, position gain, tracking tolerance."""

    speed_scale: float = 1.0
    position_gain: float = 0.3
    velocity_gain: float = 1.0
    min_move_time_s: float = 0.15
    settle_time_s: float = 0.05
    tracking_tol_rad: float = 0.02


class Arm:
    """Joint-level interface to the Diana-7 body (revolute joints ``joint1``..``joint7``)."""

    def __init__(self, world: World, body_id: int, config: ArmConfig | None = None,
                 base_position_m=(0.0, 0.0, 0.0)):
        self.world = world
        self.pb = world.pb
        self.body_id = body_id
        self.config = config or ArmConfig()
        self.T_world_base = np.eye(4)
        self.T_world_base[:3, 3] = base_position_m
        self.T_base_world = np.linalg.inv(self.T_world_base)
        self.link_index = {}
        for j in range(self.pb.getNumJoints(body_id)):
            info = self.pb.getJointInfo(body_id, j)
            self.link_index[info[12].decode()] = j
            self.link_index["joint:" + info[1].decode()] = j
        self.joint_indices = [self.link_index["joint:" + n] for n in diana7.JOINT_NAMES]
        self.tcp_link = self.link_index["tcp"]
        self.flange_link = self.link_index["flange"]
        self._forces = list(diana7.JOINT_EFFORT)

    # ------------------------------------------------------------------ state
    def joint_positions(self) -> np.ndarray:
        states = self.pb.getJointStates(self.body_id, self.joint_indices)
        return np.array([s[0] for s in states])

    def reset_joints(self, q: np.ndarray) -> None:
        """Set joint positions instantly (only for placing the arm at home before a trial)."""
        for j, qi in zip(self.joint_indices, q):
            self.pb.resetJointState(self.body_id, j, float(qi), 0.0)
        self.hold(q)

    def hold(self, q: np.ndarray) -> None:
        """Command position control toward ``q`` with the rated joint torques."""
        c = self.config
        self.commanded_q = np.array(q, dtype=np.float64)
        self.pb.setJointMotorControlArray(
            self.body_id, self.joint_indices, self.pb.POSITION_CONTROL,
            targetPositions=list(map(float, q)), targetVelocities=[0.0] * 7, forces=self._forces,
            positionGains=[c.position_gain] * 7, velocityGains=[c.velocity_gain] * 7,
        )

    def tcp_pose_world(self) -> np.ndarray:
        """Measured 4x4 tcp pose in the world frame."""
        s = self.pb.getLinkState(self.body_id, self.tcp_link, computeForwardKinematics=1)
        return pose_matrix(s[4], s[5], self.pb)

    # ------------------------------------------------------------------ kinematics
    def solve(self, T_world_tcp: np.ndarray, seeds=None, rng=None) -> ik.IKResult:
        """IK for a tcp pose in the world frame (joint limits respected)."""
        return ik.solve_ik(self.T_base_world @ T_world_tcp, seeds=seeds, rng=rng)

    def fk_tcp_world(self, q: np.ndarray) -> np.ndarray:
        return self.T_world_base @ diana7.tcp_pose(q)

    # ------------------------------------------------------------------ motion
    def move_duration(self, q0: np.ndarray, q1: np.ndarray) -> float:
        """Time [s] of a quintic joint move whose peak speed meets the velocity limits."""
        dq = np.abs(np.asarray(q1) - np.asarray(q0))
        # quintic peak velocity = 1.875 * dq / T
        t = float(np.max(1.875 * dq / (diana7.JOINT_MAX_VEL * self.config.speed_scale)))
        return max(t, self.config.min_move_time_s)

    def move_to(
        self,
        q_target: np.ndarray,
        *,
        duration_s: float | None = None,
        on_step: Callable[[], bool] | None = None,
        check_every: int = 10,
        extra_step: Callable[[], None] | None = None,
        settle: bool = True,
    ) -> tuple[bool, float]:
        """Track a joint-space path to ``q_target`` with physics stepping.

        ``on_step`` is called every ``check_every`` steps; returning True stops the
        move early (e.g. a collision). ``extra_step`` runs every step (gripper
        control). ``settle``: hold the target for the config's ``settle_time_s`` after the
        move (False: the next move of a path of waypoints starts at once). Returns
        (completed, simulated seconds).
        """
        q0 = self.joint_positions()
        q1 = np.asarray(q_target, dtype=np.float64)
        T = duration_s if duration_s is not None else self.move_duration(q0, q1)
        n = self.world.steps_for(T)
        settle_steps = self.world.steps_for(self.config.settle_time_s) if settle else 0
        for k in range(1, n + settle_steps + 1):
            s = min(k / n, 1.0)
            blend = s * s * s * (10 - 15 * s + 6 * s * s)
            self.hold(q0 + (q1 - q0) * blend)
            if extra_step is not None:
                extra_step()
            self.world.step()
            if on_step is not None and k % check_every == 0 and on_step():
                return False, k * self.world.physics.dt_s
        return True, (n + settle_steps) * self.world.physics.dt_s

    def tracking_error(self, q_target: np.ndarray) -> float:
        return float(np.max(np.abs(self.joint_positions() - np.asarray(q_target))))

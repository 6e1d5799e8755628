"""The parallel-jaw gripper: two prismatic fingers coupled by a gear constraint.

Opening (metres) is the distance between the inner pad faces, 0 .. 0.10 m.
Closing is force controlled: the left finger is driven with a force limit and
the right one follows through the gear constraint, so the jaws stay centred
like a real parallel gripper. Grip detection reads the contact points of both
pads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sbgrasp.robot import diana7
from sbgrasp.sim.world import World


@dataclass(frozen=True)
class GripperConfig:
    """grip_force_n: holding force of the driven finger (newtons); contact_force_n: the force while
    the jaws close onto the object (None: grip_force_n throughout), raised to grip_force_n over
    force_ramp_s once the fingers stop; close_speed_m_s: finger speed when closing (each finger);
    open_speed_m_s: when opening; gear_max_force_n: strength of the coupling."""

    # 80 N (was 40 N; the real range is 40-160 N): measured with benchmarks/bench_clutter_grip.py and
    # bench_grip.py (README, "The cell's ceiling"): slips of heavy objects fall, small parts still hold
    grip_force_n: float = 80.0
    contact_force_n: float | None = None
    force_ramp_s: float = 0.1
    close_speed_m_s: float = 0.1
    open_speed_m_s: float = 0.2
    gear_max_force_n: float = 200.0
    gear_erp: float = 0.2


class Gripper:
    def __init__(self, world: World, body_id: int, link_index: dict[str, int], config: GripperConfig | None = None):
        self.world = world
        self.pb = world.pb
        self.body_id = body_id
        self.config = config or GripperConfig()
        self.left = link_index["finger_left"]
        self.right = link_index["finger_right"]
        self.pad_links = (self.left, self.right)
        self._gear = self.pb.createConstraint(
            body_id, self.left, body_id, self.right, self.pb.JOINT_GEAR, [0, 1, 0], [0, 0, 0], [0, 0, 0]
        )
        self.pb.changeConstraint(self._gear, gearRatio=-1, erp=self.config.gear_erp,
                                 maxForce=self.config.gear_max_force_n)
        self._mode = "open"
        self._target_each = diana7.FINGER_STROKE_M

    # ------------------------------------------------------------------ state
    def opening(self) -> float:
        """Measured jaw opening [m] (sum of both finger positions)."""
        a, b = self.pb.getJointStates(self.body_id, [self.left, self.right])
        return float(a[0] + b[0])

    def reset_open(self, width_m: float = diana7.MAX_OPENING_M) -> None:
        """Set the fingers instantly to an opening (before a trial only)."""
        each = float(np.clip(width_m / 2, 0.0, diana7.FINGER_STROKE_M))
        for j in self.pad_links:
            self.pb.resetJointState(self.body_id, j, each, 0.0)
        self.command_open(width_m)

    # ------------------------------------------------------------------ control
    def command_open(self, width_m: float) -> None:
        """Drive both fingers to ``width_m`` total opening (position control)."""
        each = float(np.clip(width_m / 2, 0.0, diana7.FINGER_STROKE_M))
        self._mode, self._target_each = "open", each
        self.pb.setJointMotorControl2(self.body_id, self.left, self.pb.POSITION_CONTROL, targetPosition=each,
                                      force=self.config.grip_force_n * 2, maxVelocity=self.config.open_speed_m_s)
        self.pb.setJointMotorControl2(self.body_id, self.right, self.pb.POSITION_CONTROL, targetPosition=each,
                                      force=self.config.grip_force_n * 2, maxVelocity=self.config.open_speed_m_s)

    def command_close(self, force_n: float | None = None) -> None:
        """Close with force control: the left finger pushes with ``force_n`` (default grip_force_n),
        the right follows the gear."""
        self._mode = "close"
        self._close_force = float(self.config.grip_force_n if force_n is None else force_n)
        self.pb.setJointMotorControl2(self.body_id, self.left, self.pb.VELOCITY_CONTROL,
                                      targetVelocity=-self.config.close_speed_m_s, force=self._close_force)
        self.pb.setJointMotorControl2(self.body_id, self.right, self.pb.VELOCITY_CONTROL,
                                      targetVelocity=-self.config.close_speed_m_s, force=0.0)

    def close(self, max_time_s: float = 0.7) -> float:
        """Close until the fingers stop (or ``max_time_s``), at contact_force_n when set, then raise
        the force to grip_force_n over force_ramp_s; returns simulated seconds used."""
        cfg = self.config
        contact = cfg.grip_force_n if cfg.contact_force_n is None else cfg.contact_force_n
        self.command_close(contact)
        used, dt = 0.0, self.world.physics.dt_s
        chunk = self.world.steps_for(0.02)
        last = self.opening()
        while used < max_time_s:
            self.world.step(chunk)
            used += chunk * dt
            now = self.opening()
            if abs(now - last) < 1e-4 and used > 0.06:
                break
            last = now
        if contact != cfg.grip_force_n:
            n = max(1, int(round(cfg.force_ramp_s / (chunk * dt))))
            for k in range(1, n + 1):
                self.command_close(contact + (cfg.grip_force_n - contact) * k / n)
                self.world.step(chunk)
                used += chunk * dt
        return used

    def open_to(self, width_m: float, max_time_s: float = 0.5) -> float:
        self.command_open(width_m)
        used, dt = 0.0, self.world.physics.dt_s
        chunk = self.world.steps_for(0.02)
        while used < max_time_s:
            self.world.step(chunk)
            used += chunk * dt
            if abs(self.opening() - 2 * self._target_each) < 1e-3:
                break
        return used

    def reapply_command(self) -> None:
        """Issue the last open / close command again (motor targets are not part of a saved state)."""
        if self._mode == "close":
            self.command_close(getattr(self, "_close_force", None))
        else:
            self.command_open(2 * self._target_each)

    @property
    def command_state(self) -> tuple[str, float]:
        """(mode, per-finger target [m]) of the last command."""
        return self._mode, self._target_each

    def set_command_state(self, state: tuple[str, float]) -> None:
        self._mode, self._target_each = state
        self.reapply_command()

    # ------------------------------------------------------------------ sensing
    def pad_contacts(self, body_id: int) -> tuple[bool, bool]:
        """Whether the left and the right pad touch ``body_id``."""
        left = bool(self.pb.getContactPoints(self.body_id, body_id, self.left, -1))
        right = bool(self.pb.getContactPoints(self.body_id, body_id, self.right, -1))
        return left, right

    def is_gripping(self, body_id: int) -> bool:
        """True when both pads touch ``body_id`` (the object is held between the jaws)."""
        left, right = self.pad_contacts(body_id)
        return left and right

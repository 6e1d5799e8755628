"""Rehearsals: execute a grasp in a mirror of the current scene, never in the scene itself.

A :class:`Rehearsal` owns a second PyBullet client with the same cell (same
:class:`~sbgrasp.sim.cell.CellConfig`, so the same physics, arm, gripper and
attempt settings). :meth:`Rehearsal.mirror` copies the real cell's state into
it -- every object (same URDF, base pose and velocity), every robot joint
(position and velocity) and the arm / gripper motor commands -- and returns a
:class:`MirroredScene` on which any number of grasps can be tried; each try
starts again from the mirrored state.

Why a second client and not ``saveState`` / ``restoreState`` in the real one:
measured in this cell, a bare save-restore pair (no rehearsal in between)
already changes the continuation by about 1e-10 m (the contact cache is not
part of the saved state), so a scene that had been rehearsed in would no
longer be the scene a detector without rehearsals sees. The real client is
never stepped, written or restored here (tested bit for bit). The mirror is
not bit-identical to the real scene either (fresh contact caches), so a
rehearsal predicts an attempt, it does not replay it (the physics oracle can also
try small perturbations of a grasp it confirms: its ``perturbations``).

Cost (measured on a clutter scene, issue 32): :meth:`Rehearsal.mirror` takes about 0.08 s (once
per detect call), each :meth:`MirroredScene.try_grasp` restores the saved state (about 6 us) and
then simulates the attempt until its outcome is known (``decide_only``: about 850 steps of 1/240 s,
3.5 s simulated), 95 % of its time inside the engine. A rehearsal costs what its physics costs:
fewer rehearsals (:mod:`sbgrasp.detectors.physics_oracle`) is where time can be saved.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from sbgrasp.grasp import Grasp
from sbgrasp.sim.attempt import AttemptResult, execute_grasp


@dataclass(frozen=True)
class MirroredObject:
    """One scene object of the real cell: its pybullet id there and the URDF it was loaded from."""

    body_id: int
    urdf_path: str


class MirroredScene:
    """The real cell's state at one moment, copied into the rehearsal client.

    Valid until the next :meth:`Rehearsal.mirror` call (one mirror at a time).
    ``rng_seed``: the seed sequence of the IK generator the real attempt will use, so a
    rehearsal solves the same IK problem the same way.
    """

    def __init__(self, rehearsal: "Rehearsal", generation: int, id_map: dict[int, int], state_id: int,
                 arm_command: np.ndarray, gripper_command: tuple, rng_seed: tuple):
        self._rehearsal = rehearsal
        self._generation = generation
        self.id_map = dict(id_map)  # real body id -> mirror body id
        self._reverse = {v: k for k, v in id_map.items()}
        self._state_id = state_id
        self._arm_command = arm_command
        self._gripper_command = gripper_command
        self.rng_seed = tuple(rng_seed)
        self.simulated = 0
        self.wall_s = 0.0

    @property
    def valid(self) -> bool:
        return self._rehearsal.generation == self._generation and not self._rehearsal.closed

    def try_grasp(self, grasp_world: Grasp, target: int | None = None) -> AttemptResult:
        """Execute ``grasp_world`` (world frame) from the mirrored state; ``target``: a real body id
        that must be lifted (None: any object). Ids in the result are the real cell's."""
        if not self.valid:
            raise RuntimeError("this mirrored scene is stale: the rehearsal client mirrored another state since")
        t0 = time.perf_counter()
        cell = self._rehearsal.cell
        pb = cell.world.pb
        pb.restoreState(stateId=self._state_id)
        cell.arm.hold(self._arm_command)
        cell.gripper.set_command_state(self._gripper_command)
        mirror_target = self.id_map.get(target) if target is not None else None
        bodies = list(self.id_map.values())
        before = {b: np.asarray(pb.getBasePositionAndOrientation(b)[0]) for b in bodies}
        result = execute_grasp(cell, grasp_world, bodies, target=mirror_target,
                               config=cell.config.attempt, rng=np.random.default_rng(list(self.rng_seed)),
                               decide_only=True)
        moved = [float(np.linalg.norm(np.asarray(pb.getBasePositionAndOrientation(b)[0]) - p0))
                 for b, p0 in before.items() if not (result.success and b == result.lifted_object)]
        self.simulated += 1
        self.wall_s += time.perf_counter() - t0
        return dataclasses.replace(
            result, max_disturbance_m=max(moved, default=0.0),
            lifted_object=self._reverse.get(result.lifted_object) if result.lifted_object is not None else None,
            touched_objects=[self._reverse.get(b, b) for b in result.touched_objects])


class Rehearsal:
    """A second client with the same cell; built once, re-filled by :meth:`mirror`."""

    def __init__(self, config):
        from sbgrasp.sim.cell import Cell

        # the mirror never renders: TinyRenderer keeps it away from the EGL plugin
        cfg = dataclasses.replace(config, camera=config.camera.replace(renderer="tiny"))
        self.cell = Cell(cfg)
        self.generation = 0
        self.closed = False
        self._state_id: int | None = None

    def mirror(self, real_cell, objects: list[MirroredObject], rng_seed: tuple) -> MirroredScene:
        """Copy ``real_cell``'s current state (the listed objects, the robot, its commands).
        Reads the real client only."""
        if self.closed:
            raise RuntimeError("the rehearsal client is closed")
        cell = self.cell
        pb, real = cell.world.pb, real_cell.world.pb
        if self._state_id is not None:
            pb.removeState(self._state_id)
            self._state_id = None
        cell.rebuild()
        # the realism factors' draws of the real scene (pads, object friction, mass, centre of mass)
        state = getattr(real_cell, "realism_state", None)
        if state is not None:
            from sbgrasp.sim import realism

            realism.apply_pads(cell.world, cell.robot_id, cell.gripper.pad_links, state.pads)
        id_map = {}
        for obj in objects:
            pos, orn = real.getBasePositionAndOrientation(obj.body_id)
            urdf = state.urdfs.get(obj.body_id, obj.urdf_path) if state is not None else obj.urdf_path
            new = cell.world.load_object(urdf, (0.0, 0.0, -5.0 - len(id_map)))
            if state is not None:
                realism.apply_object(cell.world, new, state.objects.get(obj.body_id))
            pb.resetBasePositionAndOrientation(new, pos, orn)
            lin, ang = real.getBaseVelocity(obj.body_id)
            pb.resetBaseVelocity(new, lin, ang)
            id_map[obj.body_id] = new
        robot, real_robot = cell.robot_id, real_cell.robot_id
        n = real.getNumJoints(real_robot)
        for j, state in enumerate(real.getJointStates(real_robot, list(range(n)))):
            pb.resetJointState(robot, j, state[0], state[1])
        arm_command = np.array(real_cell.arm.commanded_q, dtype=np.float64)
        gripper_command = real_cell.gripper.command_state
        cell.arm.hold(arm_command)
        cell.gripper.set_command_state(gripper_command)
        self._state_id = pb.saveState()
        self.generation += 1
        return MirroredScene(self, self.generation, id_map, self._state_id, arm_command, gripper_command, rng_seed)

    def close(self) -> None:
        if not self.closed:
            self.cell.close()
            self.closed = True

"""The grasp cell core: one scene in the simulated Diana-7 cell, and what can be done with it.

:class:`GraspCell` is the one place where a scene is built, observed, grasped and
bookkept. The gymnasium environments (:mod:`sbgrasp.envs.grasp_env`) and the trial
runner (:mod:`sbgrasp.trials.episode`) are thin clients of it; it imports neither gymnasium
nor anything above the simulator (its ground truth is :class:`sbgrasp.core.PrivilegedObject`),
so it can be driven without an environment. Its surface:

- ``reset_isolated`` / ``reset_clutter``: build a scene from a seed (counters back to 0);
- ``observe()``: render the camera (a fresh noise draw from the observation stream);
- ``plan(grasp_world, target)``: IK for the pre-grasp, the approach line and the grasp pose
  and the reachability checks, once; a :class:`GraspPlan` that says why when it is
  unreachable;
- ``execute(plan)``: run the attempt along that plan as it is (no second IK solve) and do
  the bookkeeping (attempts, successes, removed and fallen objects, disturbance);
- ``record_no_grasp()``: count an attempt the detector had no grasp for (nothing executes);
- privileged ground truth: ``privileged_objects()``, ``probe()`` (a mirror of the scene for
  rehearsals), ``nearest_object``, ``workspace_box``.

(It lived in ``sbgrasp.envs.grasp_cell``, which re-exports it.)

Random streams (unchanged from the env's; they make results reproducible): observation ``k``
of scene seed ``s`` draws its noise from ``default_rng([s, 3, k])``; the IK of executed attempt
``a`` (counting executed attempts only, not ``no_grasp`` ones) from ``default_rng([s, 2, a])``,
which :meth:`GraspCell.plan` uses by default; reachability checks (the envs' ``is_reachable``,
the trial runner's reachability filter) use :data:`REACHABILITY_IK_SEED`. The IK draws from its
stream only when the seeded starts (the current posture, the home posture turned toward the
target, the default posture) all fail and it falls back to random restarts; a plan records
whether it did (``GraspPlan.restarts_drawn``): a plan that drew nothing is the same whatever
stream it was given.
The realism factors (``CellConfig.realism``, :mod:`sbgrasp.sim.realism`) draw from their own
children of the scene seed: the scene's camera offset, pads and object properties when it is
built, and the execution offset of executed attempt ``a``, which :meth:`GraspCell.plan` applies
(``GraspPlan.executed_grasp``). Under the ideal profile nothing is drawn.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sbgrasp.core.outcome import Outcome
from sbgrasp.core.privileged import PrivilegedObject
from sbgrasp.grasp import Grasp
from sbgrasp.sim.attempt import AttemptResult, PathPlan, execute_path, plan_grasp
from sbgrasp.sim.cell import Cell, CellConfig
from sbgrasp.sim.realism import execution_offset
from sbgrasp.sim.scenes import SceneBuilder, SceneConfig

#: the IK stream of reachability checks (the envs' ``is_reachable``, the trial runner's reachability
#: filter): seed 0, apart from the attempts' own streams (see the module docstring)
REACHABILITY_IK_SEED = 0


def attempt_ik_seed(scene_seed: int, executed_attempts: int) -> tuple[int, int, int]:
    """The seed sequence of the IK stream of an executed attempt (see the module docstring)."""
    return (int(scene_seed), 2, int(executed_attempts))


def _offset_grasp(grasp: Grasp, offset: np.ndarray) -> Grasp:
    """The grasp whose pose is ``grasp.pose() @ offset`` (an offset in the grasp frame)."""
    T = grasp.pose() @ offset
    return Grasp(rotation=T[:3, :3].copy(), translation=T[:3, 3].copy(), width=grasp.width, depth=grasp.depth,
                 score=grasp.score, height=grasp.height, object_id=grasp.object_id)


def _rng(ik_seed) -> np.random.Generator:
    return np.random.default_rng(list(ik_seed) if isinstance(ik_seed, (tuple, list)) else ik_seed)


@dataclass(frozen=True)
class GraspPlan:
    """A grasp planned in one cell state: the joint waypoints [q_pre, ..., q_grasp] or, when
    unreachable, ``path=None`` and ``reason``. Executable once, in the state it was planned in.

    ``ik_seed``: the seed sequence of the IK stream it was solved with; ``restarts_drawn``: whether
    the IK needed random restarts from that stream (False: the plan does not depend on the
    stream); ``flipped``: the fingers were swapped (the same parallel-jaw grasp) to reach it;
    ``executed_grasp``: with the realism factor ``execution`` on, the grasp pose the arm actually
    goes to (the commanded ``grasp_world`` moved by the attempt's offset), else None.
    """

    grasp_world: Grasp
    target: int | None
    path: tuple | None
    flipped: bool
    reason: str
    ik_seed: object
    restarts_drawn: bool
    ik_s: float
    state: int = field(repr=False)
    executed_grasp: Grasp | None = None

    @property
    def reachable(self) -> bool:
        return self.path is not None


def _path_plan(plan: GraspPlan) -> PathPlan:
    """The :class:`~sbgrasp.sim.attempt.PathPlan` a plan executes (its waypoints as a list)."""
    return PathPlan(None if plan.path is None else list(plan.path), plan.flipped, plan.reason)


@dataclass
class AttemptReport:
    """What :meth:`GraspCell.execute` did: the attempt's result (``lifted_object`` is a body id),
    the lifted object's name (success only), the objects that left the table, and how far every
    object that was not lifted moved ([name, metres], fallen ones included)."""

    result: AttemptResult
    lifted_name: str | None
    fallen: list[str]
    disturbance: list[tuple[str, float]]
    objects_remaining: list[str]

    @property
    def outcome(self) -> Outcome:
        """The attempt's :class:`~sbgrasp.core.outcome.Outcome` (a ``str`` enum)."""
        return self.result.outcome

    @property
    def cleared(self) -> bool:
        return not self.objects_remaining


class GraspCell:
    """One simulated cell with one scene at a time (see the module docstring).

    ``config``: the :class:`~sbgrasp.sim.cell.CellConfig`; ``catalogue``: the object catalogue
    (default: the shipped and user libraries). ``close()`` releases the PyBullet clients.
    """

    def __init__(self, config: CellConfig | None = None, catalogue=None):
        self.config = config or CellConfig()
        self.cell = Cell(self.config)
        try:
            self.builder = SceneBuilder(self.cell, catalogue)
        except BaseException:
            self.cell.close()
            raise
        self.scene = None
        self.seed = 0
        self.attempts = 0          # executed attempts of this scene (the IK stream index)
        self.no_grasps = 0         # attempts the detector had no grasp for (nothing executed)
        self.successes = 0
        self.objects_placed = 0
        self.removed: list[str] = []
        self.last_frame = None     # the last observation's CameraFrame
        self.last_result: AttemptResult | None = None
        self.closed = False
        self._obs_count = 0
        self._state = 0            # bumped whenever the simulation changes: plans of older states are stale
        self._rehearsal = None     # sbgrasp.sim.rehearsal.Rehearsal, built on the first probe()

    # ------------------------------------------------------------------ scene
    @property
    def catalogue(self):
        return self.builder.catalogue

    def _require(self, what: str, scene: bool = True) -> None:
        if self.closed:
            raise RuntimeError(f"GraspCell.{what}() called after close()")
        if scene and self.scene is None:
            raise RuntimeError(f"GraspCell.{what}(): no scene yet (reset first)")

    def _begin_scene(self, scene, seed: int) -> None:
        # objects may sleep from the first attempt on (the scene build itself is not affected)
        self.cell.world.allow_sleep(scene.body_ids)
        self.scene = scene
        self.seed = int(seed)
        self.objects_placed = len(scene.objects)
        self.attempts = self.no_grasps = self.successes = 0
        self.removed = []
        self._obs_count = 0
        self.last_result = None
        self._state += 1

    def reset_isolated(self, name: str, pose_index: int, seed: int) -> None:
        """One object alone on the table in resting pose ``pose_index`` (seeded yaw and jitter)."""
        self._require("reset_isolated", scene=False)
        self._begin_scene(self.builder.build_isolated(name, pose_index=pose_index, seed=seed), seed)

    def reset_clutter(self, seed: int, scene_config: SceneConfig) -> None:
        """A clutter scene from ``seed`` and ``scene_config``."""
        self._require("reset_clutter", scene=False)
        self._begin_scene(self.builder.build_clutter(seed, scene_config), seed)

    # ------------------------------------------------------------------ observe
    def observe(self):
        """Render the camera: a :class:`~sbgrasp.sim.camera.CameraFrame` (also ``last_frame``)."""
        self._require("observe", scene=False)
        rng = np.random.default_rng([self.seed, 3, self._obs_count])
        self._obs_count += 1
        self.last_frame = self.cell.camera.render(rng)
        return self.last_frame

    # ------------------------------------------------------------------ plan / execute
    def attempt_ik_seed(self) -> tuple[int, int, int]:
        """The IK stream the next executed attempt uses by default."""
        return attempt_ik_seed(self.seed, self.attempts)

    def scene_target(self, body_id: int | None) -> int | None:
        """``body_id`` when it is an object of the scene, else None (no target)."""
        if body_id is None or body_id < 0 or self.scene is None or self.scene.by_body(body_id) is None:
            return None
        return int(body_id)

    def plan(self, grasp_world: Grasp, target: int | None = None, *, ik_seed=None) -> GraspPlan:
        """Plan ``grasp_world`` (world frame) from the arm's current posture: IK for the
        pre-grasp, the approach line and the grasp, both finger assignments. ``target``: a scene
        body id that must be lifted (None: any). ``ik_seed``: the IK stream (default: the next
        attempt's, :meth:`attempt_ik_seed`). Reads the simulation only."""
        self._require("plan")
        ik_seed = self.attempt_ik_seed() if ik_seed is None else ik_seed
        rng = _rng(ik_seed)
        state0 = rng.bit_generator.state
        # realism: the arm misses the commanded pose by the next executed attempt's offset (None: ideal)
        offset = execution_offset(self.config.realism, self.seed, self.attempts)
        executed = None if offset is None else _offset_grasp(grasp_world, offset)
        t0 = time.perf_counter()
        found = plan_grasp(self.cell.arm, grasp_world if executed is None else executed, self.config.attempt,
                           self.cell.arm.joint_positions(), rng)
        ik_s = time.perf_counter() - t0
        drawn = rng.bit_generator.state != state0
        if found.path is None:
            return GraspPlan(grasp_world, target, None, False, found.reason, ik_seed, drawn, ik_s, self._state,
                             executed)
        return GraspPlan(grasp_world, target, tuple(np.asarray(q, dtype=np.float64) for q in found.path),
                         bool(found.flipped), "", ik_seed, drawn, ik_s, self._state, executed)

    def execute(self, plan: GraspPlan, *, finish_motion: bool = True) -> AttemptReport:
        """Execute a plan of the current state as it is (an unreachable plan is an ``unreachable``
        attempt) and update the scene: a lifted object goes to the bin and leaves the scene, as do
        objects that fell off the table. ValueError for a plan of an earlier state.
        ``finish_motion=False``: a success that lifts the scene's last object ends with the object
        held (no carry to the bin, no return home: no outcome depends on them; see
        :func:`~sbgrasp.sim.attempt.execute_path`)."""
        self._require("execute")
        if plan.state != self._state:
            raise ValueError("this plan was made in an earlier state of the cell (the scene changed since): plan again")
        cell = self.cell
        before = {o.body_id: (o.name, cell.world.body_pose(o.body_id)[0]) for o in self.scene.objects}
        self._state += 1
        result = execute_path(cell, plan.grasp_world, _path_plan(plan), self.scene.body_ids,
                              target=plan.target, config=self.config.attempt, ik_s=plan.ik_s,
                              finish_motion=finish_motion)
        self.attempts += 1
        self.last_result = result
        disturbance = [(name, float(np.linalg.norm(cell.world.body_pose(b)[0] - p0)))
                       for b, (name, p0) in before.items() if not (result.success and b == result.lifted_object)]
        lifted_name = None
        if result.success:
            self.successes += 1
            obj = self.scene.remove(cell, result.lifted_object)
            lifted_name = obj.name if obj else None
            if lifted_name:
                self.removed.append(lifted_name)
        fallen = self._prune_fallen()
        return AttemptReport(result, lifted_name, fallen, disturbance, [o.name for o in self.scene.objects])

    def record_no_grasp(self) -> None:
        """Count an attempt without a grasp to execute (``no_grasp``). The simulation is not touched
        and the IK stream index (executed attempts) does not move."""
        self._require("record_no_grasp")
        self.no_grasps += 1

    def _prune_fallen(self) -> list[str]:
        cfg = self.config
        fallen = []
        lo, hi = self.cell.workspace_bounds()
        m = cfg.fallen_outside_margin_m
        for o in list(self.scene.objects):
            pos, _ = self.cell.world.body_pose(o.body_id)
            off_table = pos[2] < cfg.workspace_centre_m[2] - cfg.fallen_below_table_m
            outside = not (lo[0] - m <= pos[0] <= hi[0] + m and lo[1] - m <= pos[1] <= hi[1] + m)
            if off_table or outside or self.cell.in_bin(o.body_id):
                fallen.append(o.name)
                self.scene.remove(self.cell, o.body_id)
        return fallen

    # ------------------------------------------------------------------ privileged ground truth
    def privileged_objects(self) -> list[PrivilegedObject]:
        """PRIVILEGED: the objects on the table (name, body id, world-frame pose, mesh, scale class, mass)."""
        self._require("privileged_objects")
        out = []
        for o in self.scene.objects:
            info = self.catalogue.get(o.name)
            out.append(PrivilegedObject(name=o.name, body_id=o.body_id,
                                        T_world_obj=self.cell.world.body_pose_matrix(o.body_id),
                                        mesh_path=str(info.visual_mesh_path), scale_class=info.scale_class,
                                        mass_kg=float(info.mass_kg)))
        return out

    def probe(self):
        """PRIVILEGED: the scene as it is now, mirrored into a second PyBullet client
        (a :class:`~sbgrasp.sim.rehearsal.MirroredScene`, world frame) whose tries use the IK
        stream the next executed attempt uses. Valid until the next ``probe()``."""
        from sbgrasp.sim.rehearsal import MirroredObject, Rehearsal

        self._require("probe")
        if self._rehearsal is None:
            self._rehearsal = Rehearsal(self.config)
        objects = [MirroredObject(o.body_id, str(self.catalogue.get(o.name).urdf_path)) for o in self.scene.objects]
        return self._rehearsal.mirror(self.cell, objects, rng_seed=self.attempt_ik_seed())

    def nearest_object(self, point_world, max_distance_m: float | None = None) -> str | None:
        """Name of the object whose visible surface in the last observation is nearest ``point_world``
        (None if none within ``max_distance_m``, default ``config.target_match_distance_m``)."""
        self._require("nearest_object")
        best_d = self.config.target_match_distance_m if max_distance_m is None else float(max_distance_m)
        frame = self.last_frame
        if frame is None or frame.segmentation is None:
            return None
        p = np.asarray(point_world, dtype=np.float64)
        pts, labels = frame.point_cloud("world", clean=True)
        best = None
        for o in self.scene.objects:
            sel = pts[labels == o.body_id]
            if len(sel) == 0:
                continue
            d = float(np.min(np.linalg.norm(sel - p, axis=1)))
            if d < best_d:
                best, best_d = o.name, d
        return best

    def workspace_box(self) -> tuple[tuple, tuple]:
        """(min, max) world-frame corners of the box where scene objects can be (metres)."""
        self._require("workspace_box", scene=False)
        lo, hi = self.cell.workspace_bounds()
        z0 = self.config.workspace_centre_m[2]
        return ((float(lo[0]), float(lo[1]), float(z0)),
                (float(hi[0]), float(hi[1]), float(z0 + self.config.workspace_height_m)))

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Release the PyBullet clients (idempotent)."""
        if self.closed:
            return
        self.closed = True
        rehearsal, self._rehearsal = self._rehearsal, None
        self.scene = None
        try:
            if rehearsal is not None:
                rehearsal.close()
        finally:
            self.cell.close()

"""One grasp attempt with the arm: grasp (world frame) -> motion -> outcome code.

Sequence (all simulated, the arm is never teleported): joint-space move to a
pre-grasp backed off along the approach, straight-line approach, force-controlled
close, hold, straight lift, hold (optional shake), then a move over the drop bin
and release. Contacts are monitored throughout. One outcome per attempt, an
:class:`~sbgrasp.core.outcome.Outcome` (a ``str`` enum: rows and info dicts hold its string):

- ``success``: a (target) object stayed between both pads, lifted and held;
- ``unreachable``: no joint-limit-respecting IK solution for the pre-grasp,
  the approach line or the grasp pose;
- ``collision``: the arm or the hand hit the table or the scene before closing;
- ``empty``: the jaws closed on nothing;
- ``slipped``: an object was gripped but lost during lift or hold;
- ``wrong_object``: a different object than the requested target was lifted;
- ``physics_error``: the simulation blew up (non-finite or runaway state).
(``no_grasp`` — the detector gave nothing — is recorded by the caller.)

:func:`plan_grasp` solves the IK once (a :class:`PathPlan`); :func:`execute_path` runs an attempt
along such a plan; :func:`execute_grasp` does both.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from sbgrasp.robot import diana7
from sbgrasp.grasp import Grasp
from sbgrasp.sim import ik

from sbgrasp.core.outcome import OUTCOMES, Outcome  # noqa: F401  (OUTCOMES: the one definition; re-exported)


@dataclass(frozen=True)
class AttemptConfig:
    """Attempt settings (metres, seconds, newtons). Saved with every result."""

    pregrasp_distance_m: float = 0.10
    approach_time_s: float = 0.4
    approach_waypoints: int = 5
    open_margin_m: float = 0.0  # added to the grasp's width (the opening, sbgrasp.grasp) when opening
    close_max_time_s: float = 0.7
    hold_after_close_s: float = 0.25
    lift_height_m: float = 0.12
    lift_time_s: float = 0.5
    hold_after_lift_s: float = 1.0
    shake: bool = False
    shake_amplitude_m: float = 0.05
    shake_roll_rad: float = 0.3
    drop_in_bin: bool = True
    drop_height_m: float = 0.30
    empty_opening_m: float = 0.001
    pad_table_force_n: float = 10.0
    pad_object_force_n: float = 40.0
    lift_check_m: float = 0.05
    runaway_speed_m_s: float = 20.0
    # settings that were literals in the attempt code (defaults = those values: outcomes unchanged)
    posture_jump_rad: float = 0.8     # max joint change between approach waypoints before the retry from the
    #                                   previous waypoint (and its acceptance limit)
    open_max_time_s: float = 0.3      # longest time the jaws get to open (before the approach, at release)
    release_settle_s: float = 0.2     # simulated wait over the bin after opening
    retreat_time_s: float = 0.3       # back-off move to the pre-grasp after a collision during the approach
    shake_move_time_s: float = 0.2    # duration of each shake move
    # simulated time that decides no outcome (docs/guide/cell.md, "Simulated time per attempt");
    # results files written before these settings existed ran with LEGACY_TIMING
    waypoint_settle: bool = True      # the arm's settle dwell after every approach and lift waypoint (True) or
    #                                   only after the last one of each (False; each waypoint move still starts
    #                                   and ends at rest: the quintic time law). Kept on: without it a known-good
    #                                   grasp of the 17 mm cube slips in 2 of 20 seeds instead of 1 (docs/guide/cell.md)
    hold_rest_s: float = 0.1          # the hold after lifting ends once every scene object has been still (the
    #                                   scene settle thresholds) for this long, or after hold_after_lift_s; 0: the
    #                                   full hold_after_lift_s always
    bin_release: str = "remove"       # over the bin: "remove" takes the held object out of the simulation (it is
    #                                   in the bin; nothing it does there decides an outcome) and the jaws open on
    #                                   the next move; "open": open, wait release_settle_s, then move home

    #: the values of the settings above that results files without them ran with
    LEGACY_TIMING = {"waypoint_settle": True, "hold_rest_s": 0.0, "bin_release": "open"}

    def __post_init__(self):
        if self.bin_release not in ("remove", "open"):
            raise ValueError(f"AttemptConfig.bin_release must be 'remove' or 'open', not {self.bin_release!r}")
        if self.hold_rest_s < 0:
            raise ValueError(f"AttemptConfig.hold_rest_s must be >= 0, not {self.hold_rest_s}")

    @classmethod
    def from_dict(cls, data: dict) -> "AttemptConfig":
        """From :meth:`to_dict` output; keys missing in older results files take their defaults,
        except the timing settings added later, which take the values those runs had
        (:attr:`LEGACY_TIMING`)."""
        return cls(**{**cls.LEGACY_TIMING, **data})

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class AttemptResult:
    """Outcome of one attempt. ``outcome``: an :class:`~sbgrasp.core.outcome.Outcome` (equal to,
    and JSON-encoded as, its string); ``lifted_object`` is the pybullet id of the held object (or None);
    ``timings_s`` holds wall-clock seconds per phase; ``sim_time_s`` the simulated seconds;
    ``sim_phases_s`` the simulated seconds per motion phase (:data:`SIM_PHASES`, phases that did
    not run are absent; they sum to ``sim_time_s``)."""

    outcome: Outcome
    success: bool
    lifted_object: int | None = None
    touched_objects: list[int] = field(default_factory=list)
    collided_with: str | None = None
    detail: str = ""
    timings_s: dict = field(default_factory=dict)
    sim_time_s: float = 0.0
    flipped: bool = False
    max_disturbance_m: float | None = None  # rehearsals only: how far the other objects moved (m)
    sim_phases_s: dict = field(default_factory=dict)


#: The motion phases of an attempt, in order, whose simulated seconds ``sim_phases_s`` reports:
#: the joint move to the pre-grasp, opening the jaws, the straight approach, closing, the hold
#: after closing, the lift, the hold after lifting (and the shake), the carry over the bin, the
#: release (opening, and the wait over the bin), the move back home, and the retreat after a
#: collision (back along the approach and home); ``other`` collects steps outside them (none today).
SIM_PHASES = ("to_pregrasp", "open", "approach", "close", "hold_grip", "lift", "hold", "transport", "release",
              "home", "retreat", "other")


class _PhaseTimer:
    """Wall-clock seconds per coarse phase (``timings``) and simulated seconds per motion phase
    (``sim``, :data:`SIM_PHASES`) of one attempt."""

    def __init__(self, world):
        self.t = time.perf_counter()
        self.timings: dict[str, float] = {}
        self.world = world
        self.sim_t = world.sim_time_s
        self.sim: dict[str, float] = {}

    def mark(self, name: str) -> None:
        now = time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + now - self.t
        self.t = now

    def sim_mark(self, phase: str) -> None:
        """Book the simulated time since the last ``sim_mark`` to ``phase`` (nothing when none passed)."""
        now = self.world.sim_time_s
        if now > self.sim_t:
            self.sim[phase] = round(self.sim.get(phase, 0.0) + now - self.sim_t, 9)
        self.sim_t = now


def _flip_about_approach(R: np.ndarray) -> np.ndarray:
    """The same parallel-jaw grasp with the fingers swapped (rotation by pi about x)."""
    return R @ np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class PathPlan:
    """What :func:`plan_grasp` found for one grasp: ``path``, the joint waypoints [q_pre, ...,
    q_grasp] (each an array of the arm's joint positions, radians) from the pre-grasp along the
    approach line to the grasp pose, or None when unreachable; ``flipped``: the fingers were
    swapped (the same parallel-jaw grasp, rotated by pi about the approach) to reach it;
    ``reason``: why it is unreachable ("" when reachable)."""

    path: list[np.ndarray] | None
    flipped: bool = False
    reason: str = ""

    @property
    def reachable(self) -> bool:
        return self.path is not None


#: why :func:`plan_grasp` found no path
NO_IK_REASON = "no IK solution for the pre-grasp, approach or grasp pose within the joint limits"


def plan_grasp(arm, grasp_world: Grasp, config: AttemptConfig, q_start: np.ndarray,
               rng: np.random.Generator) -> PathPlan:
    """IK for pre-grasp, approach line and grasp (``grasp_world``: world frame, metres) from the
    joint positions ``q_start`` (radians); tries both finger assignments and keeps the one whose
    pre-grasp the arm reaches soonest. ``rng``: the IK's random restarts (drawn only when the
    seeded starts fail). A :class:`PathPlan`, with ``path=None`` and the reason when unreachable.
    """
    best = None
    for flipped in (False, True):
        R = np.asarray(grasp_world.rotation)
        if flipped:
            R = _flip_about_approach(R)
        T_grasp = diana7.tcp_target_from_grasp(R, grasp_world.translation, grasp_world.depth)
        approach = R[:, 0]
        path = []
        seed = q_start
        ok = True
        n = config.approach_waypoints
        for k in range(n + 1):
            T = T_grasp.copy()
            T[:3, 3] = T_grasp[:3, 3] - approach * config.pregrasp_distance_m * (1.0 - k / n)
            res = arm.solve(T, seeds=[seed], rng=rng)
            if not res.success:
                ok = False
                break
            q = ik.wrap_to_seed(res.q, seed)
            if k > 0 and np.max(np.abs(q - seed)) > config.posture_jump_rad:
                # the approach line flipped the arm's posture: retry this waypoint from the previous one only
                res2 = ik.solve_ik(arm.T_base_world @ T, seeds=[seed], config=ik.IKConfig(restarts=0))
                if not res2.success or np.max(np.abs(res2.q - seed)) > config.posture_jump_rad:
                    ok = False
                    break
                q = res2.q
            path.append(q)
            seed = q
        if not ok:
            continue
        cost = float(np.max(np.abs(path[0] - q_start) / diana7.JOINT_MAX_VEL))
        if best is None or cost < best[0]:
            best = (cost, path, flipped)
    if best is None:
        return PathPlan(None, False, NO_IK_REASON)
    return PathPlan(best[1], best[2])


def execute_grasp(cell, grasp_world: Grasp, scene_objects: list[int], *, target: int | None = None,
                  config: AttemptConfig | None = None, rng: np.random.Generator | None = None,
                  decide_only: bool = False) -> AttemptResult:
    """Run one attempt in ``cell`` for a grasp in the world frame.

    ``scene_objects``: pybullet ids of the objects on the table; ``target``: the object
    that must be lifted (None: any object counts). The arm starts wherever it is.
    ``decide_only``: stop as soon as the outcome is known (no retreat, no carrying to the
    bin, no return home): for rehearsals (:mod:`sbgrasp.sim.rehearsal`), whose state is thrown away.
    """
    cfg = config or AttemptConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    t0 = time.perf_counter()
    plan = plan_grasp(cell.arm, grasp_world, cfg, cell.arm.joint_positions(), rng)
    return execute_path(cell, grasp_world, plan, scene_objects, target=target, config=cfg,
                        decide_only=decide_only, ik_s=time.perf_counter() - t0)


def execute_path(cell, grasp_world: Grasp, plan: PathPlan, scene_objects: list[int], *, target: int | None = None,
                 config: AttemptConfig | None = None, decide_only: bool = False, ik_s: float = 0.0,
                 finish_motion: bool = True) -> AttemptResult:
    """Run one attempt along a planned path (:func:`plan_grasp`'s :class:`PathPlan`: its joint
    waypoints and ``flipped``; an unreachable plan is reported as ``unreachable`` with its reason).
    ``ik_s``: the wall-clock seconds the planning took (reported as the "ik" phase). Uses no
    random numbers: the same plan in the same state gives the same attempt.

    ``finish_motion=False``: after a success that lifted the last object of the scene, the arm
    does not carry it to the bin and return home (nothing is left that the motion could move, so
    no outcome depends on it; the caller removes the object). The trial runner passes False
    unless it records a video."""
    cfg = config or AttemptConfig()
    world, arm, gripper = cell.world, cell.arm, cell.gripper
    retreat = _no_op if decide_only else _retreat
    release_and_home = _no_op if decide_only else _release_and_home
    lift_empty = _no_op if decide_only else _lift
    pb = world.pb
    timer = _PhaseTimer(world)
    timer.timings["ik"] = float(ik_s)
    sim0 = world.sim_time_s
    robot = arm.body_id
    pad_links = set(gripper.pad_links)

    def result(outcome: Outcome, **kw) -> AttemptResult:
        timer.mark("other")
        timer.sim_mark("other")  # nothing is left unbooked; the phases above cover every step
        return AttemptResult(outcome=outcome, success=outcome is Outcome.SUCCESS, timings_s=timer.timings,
                             sim_time_s=world.sim_time_s - sim0, sim_phases_s=timer.sim, **kw)

    if plan.path is None:
        return result(Outcome.UNREACHABLE, detail=plan.reason)
    path, flipped = plan.path, bool(plan.flipped)

    collision: dict = {}

    def check_free_motion() -> bool:
        """Any robot contact with the table or an object during a free-space move is a collision."""
        for c in pb.getContactPoints(bodyA=robot):
            other = c[2]
            if other == robot:
                continue
            collision["with"] = ("table" if other == cell.table_id
                                 else ("bin" if other == cell.bin_id else f"object {other}"))
            return True
        return False

    def check_approach() -> bool:
        for c in pb.getContactPoints(bodyA=robot):
            other, link, force = c[2], c[3], c[9]
            if other == robot:
                continue
            if link in pad_links:
                if other == cell.table_id and force < cfg.pad_table_force_n:
                    continue
                if other in scene_objects and force < cfg.pad_object_force_n:
                    continue
            what = "table" if other == cell.table_id else ("bin" if other == cell.bin_id else f"object {other}")
            if target is not None and other == target:
                what = f"the target, object {other}"
            part = "base" if link < 0 else pb.getJointInfo(robot, link)[12].decode()
            collision["with"] = f"{what} ({part}, {force:.0f} N)"
            return True
        return False

    width_open = float(min(diana7.MAX_OPENING_M, grasp_world.width + cfg.open_margin_m))
    sim = timer.sim_mark
    gripper.command_open(width_open)
    completed, _ = arm.move_to(path[0], on_step=check_free_motion)
    sim("to_pregrasp")
    timer.mark("motion")
    if not completed:
        retreat(cell, cfg, timer=timer)
        timer.mark("motion")
        return result(Outcome.COLLISION, collided_with=collision.get("with"),
                      detail="hit the scene on the way to the pre-grasp", flipped=flipped)
    gripper.open_to(width_open, max_time_s=cfg.open_max_time_s)
    sim("open")
    seg = cfg.approach_time_s / max(1, len(path) - 1)
    for i, q in enumerate(path[1:], start=2):
        completed, _ = arm.move_to(q, duration_s=seg, on_step=check_approach, check_every=5,
                                   settle=cfg.waypoint_settle or i == len(path))
        if not completed:
            break
    sim("approach")
    timer.mark("motion")
    if not completed:
        retreat(cell, cfg, back_to=path[0], timer=timer)
        timer.mark("motion")
        return result(Outcome.COLLISION, collided_with=collision.get("with"), flipped=flipped,
                      detail=f"hit the scene during the approach: {collision.get('with')}")

    gripper.close(max_time_s=cfg.close_max_time_s)
    sim("close")
    world.step(world.steps_for(cfg.hold_after_close_s))
    sim("hold_grip")
    touched = [b for b in scene_objects if any(gripper.pad_contacts(b))]
    timer.mark("grip")
    closed_to = gripper.opening()
    if closed_to < cfg.empty_opening_m or not touched:
        lift_empty(cell, cfg, path[-1])
        sim("lift")
        release_and_home(cell, cfg, over_bin=False, timer=timer)
        timer.mark("lift")
        return result(Outcome.EMPTY, detail=f"jaws closed to {closed_to * 1000:.1f} mm on nothing", flipped=flipped)
    z_before = {b: world.body_pose(b)[0][2] for b in scene_objects}

    _lift(cell, cfg, path[-1])
    sim("lift")
    _hold(cell, cfg, scene_objects)
    if cfg.shake:
        _shake(cell, cfg)
    sim("hold")
    timer.mark("lift")

    if _physics_broken(cell, scene_objects, cfg):
        return result(Outcome.PHYSICS_ERROR, detail="non-finite or runaway object state", flipped=flipped,
                      touched_objects=touched)
    held = [b for b in scene_objects
            if gripper.is_gripping(b) and world.body_pose(b)[0][2] > z_before[b] + cfg.lift_check_m
            and not pb.getContactPoints(b, cell.table_id)]
    lifted = held[0] if held else None
    if lifted is None:
        release_and_home(cell, cfg, over_bin=False, timer=timer)
        timer.mark("motion")
        return result(Outcome.SLIPPED, touched_objects=touched, detail="object lost during lift or hold",
                      flipped=flipped)
    if target is not None and target not in held:
        release_and_home(cell, cfg, over_bin=cfg.drop_in_bin, timer=timer, held=[lifted])
        timer.mark("motion")
        return result(Outcome.WRONG_OBJECT, lifted_object=lifted, touched_objects=touched, flipped=flipped)
    if target is not None:
        lifted = target
    if finish_motion or len(scene_objects) > 1:
        release_and_home(cell, cfg, over_bin=cfg.drop_in_bin, timer=timer, held=[lifted])
    timer.mark("motion")
    return result(Outcome.SUCCESS, lifted_object=lifted, touched_objects=touched, flipped=flipped)


def _no_op(*args, **kwargs) -> None:
    return None


def _lift(cell, cfg: AttemptConfig, q_grasp: np.ndarray) -> None:
    """Straight lift of the tcp by ``lift_height_m`` along world z, orientation kept."""
    arm = cell.arm
    T = arm.fk_tcp_world(q_grasp)
    waypoints = []
    seed = q_grasp
    for k in (1, 2, 3):
        Tk = T.copy()
        Tk[2, 3] += cfg.lift_height_m * k / 3
        res = ik.solve_ik(arm.T_base_world @ Tk, seeds=[seed], config=ik.IKConfig(restarts=0))
        if not res.success:
            break
        waypoints.append(res.q)
        seed = res.q
    if not waypoints:  # cannot lift straight: go straight up in joint space toward home
        waypoints = [ik.DEFAULT_SEED]
    for i, q in enumerate(waypoints, start=1):
        arm.move_to(q, duration_s=cfg.lift_time_s / len(waypoints), settle=cfg.waypoint_settle or i == len(waypoints))


def _hold(cell, cfg: AttemptConfig, objects: list[int]) -> None:
    """The hold after lifting: ``hold_after_lift_s``, or (``hold_rest_s`` > 0) until every object of
    ``objects`` has been still for ``hold_rest_s`` (checked every 10 steps, with the scene settle
    thresholds of :meth:`~sbgrasp.sim.world.World.is_still`): the arm holds still, so a scene at rest
    stays at rest and the rest of the hold would decide nothing."""
    world = cell.world
    total = world.steps_for(cfg.hold_after_lift_s)
    if cfg.hold_rest_s <= 0:
        world.step(total)
        return
    chunk = min(10, total)
    need = world.steps_for(cfg.hold_rest_s)
    done = still_for = 0
    while done < total:
        n = min(chunk, total - done)
        world.step(n)
        done += n
        still_for = still_for + n if all(world.is_still(b) for b in objects) else 0
        if still_for >= need:
            return


def _shake(cell, cfg: AttemptConfig) -> None:
    arm = cell.arm
    q0 = arm.joint_positions()
    for sign in (1, -1):
        q = q0.copy()
        q[6] += sign * cfg.shake_roll_rad
        arm.move_to(q, duration_s=cfg.shake_move_time_s)
    T = arm.fk_tcp_world(q0)
    for dy in (cfg.shake_amplitude_m, -cfg.shake_amplitude_m, 0.0):
        Tk = T.copy()
        Tk[1, 3] += dy
        res = ik.solve_ik(arm.T_base_world @ Tk, seeds=[q0], config=ik.IKConfig(restarts=0))
        if res.success:
            arm.move_to(res.q, duration_s=cfg.shake_move_time_s)


def _release_and_home(cell, cfg: AttemptConfig, over_bin: bool, timer: _PhaseTimer | None = None,
                      held: list[int] | None = None) -> None:
    """Carry to the bin (optionally), release, and return to the home posture. ``held``: the objects
    in the hand (pybullet ids), which ``bin_release="remove"`` takes out of the simulation over the
    bin (moved into the bin, at rest: the caller removes them before the next step)."""
    arm, gripper = cell.arm, cell.gripper
    sim = timer.sim_mark if timer is not None else _no_op
    if over_bin:
        arm.move_to(cell.q_bin)
        sim("transport")
        if cfg.bin_release == "remove" and held:
            _into_bin(cell, held)
            gripper.command_open(diana7.MAX_OPENING_M)  # the jaws open during the next move
            if np.allclose(cell.q_bin, cell.q_home):
                return
            arm.move_to(cell.q_home)
            sim("home")
            return
        gripper.open_to(diana7.MAX_OPENING_M, max_time_s=cfg.open_max_time_s)
        cell.world.step(cell.world.steps_for(cfg.release_settle_s))
    else:
        gripper.open_to(diana7.MAX_OPENING_M, max_time_s=cfg.open_max_time_s)
    sim("release")
    arm.move_to(cell.q_home)
    sim("home")


def _into_bin(cell, bodies: list[int]) -> None:
    """Put ``bodies`` at rest on the bin's floor (where the open jaws would drop them), one above
    the other; ``cell.in_bin`` holds for each."""
    pb = cell.world.pb
    bx, by = cell.config.bin_centre_xy_m
    for k, b in enumerate(bodies):
        pb.resetBasePositionAndOrientation(b, [bx, by, diana7.TABLE_TOP_Z_M + 0.02 + 0.05 * k], [0.0, 0.0, 0.0, 1.0])
        pb.resetBaseVelocity(b, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])


def _retreat(cell, cfg: AttemptConfig, back_to: np.ndarray | None = None, timer: _PhaseTimer | None = None) -> None:
    arm = cell.arm
    if back_to is not None:
        arm.move_to(back_to, duration_s=cfg.retreat_time_s)
    arm.move_to(cell.q_home)
    if timer is not None:
        timer.sim_mark("retreat")


def _physics_broken(cell, objects: list[int], cfg: AttemptConfig) -> bool:
    pb = cell.world.pb
    for b in objects:
        pos, _ = pb.getBasePositionAndOrientation(b)
        lin, _ = pb.getBaseVelocity(b)
        if not np.all(np.isfinite(pos)) or np.linalg.norm(lin) > cfg.runaway_speed_m_s:
            return True
    return False

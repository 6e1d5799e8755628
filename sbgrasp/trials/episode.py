"""One trial of a protocol in one environment: observe, detect, pick a grasp, attempt, record.

Used by every backend (in-process, worker processes, Ray), so results are the
same whatever runs them. Rows are :mod:`sbgrasp.trials.records` records.

The trial drives the env's cell core (:class:`sbgrasp.sim.grasp_cell.GraspCell`,
``env.unwrapped.grasp_cell``) through its public surface: observe, plan, execute, the
``no_grasp`` bookkeeping and the privileged ground truth; of the env it uses ``reset``, the
action-frame helpers (``to_world``, ``probe``, ``observation``) and ``episode_end``. Every grasp
that executes is planned once and executed as planned.

Reachability (``select="reachable"``): a candidate counts as reachable when its IK succeeds with
the reachability stream (seed 0, ``REACHABILITY_IK_SEED``), as it always has; the attempt then
executes with its own IK stream. Their plans are the same computation unless the IK fell back to
random restarts (``GraspPlan.restarts_drawn``), so the reachability plan is executed as it is;
only when it drew restarts is the grasp planned again in the attempt's stream (what the attempt
executed before plans were kept), which keeps every outcome as it was.
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from sbgrasp.core.outcome import Outcome
from sbgrasp.detectors.base import DetectorInput
from sbgrasp.trials.protocol import Protocol, TrialSpec
from sbgrasp.trials.records import AttemptRecord, TrialRecord


def make_env(protocol: Protocol, render: bool = False):
    """The gymnasium environment a protocol runs in (settings from the protocol only)."""
    import dataclasses

    from sbgrasp.envs.grasp_env import ClutterGraspEnv, IsolatedGraspEnv
    from sbgrasp.sim.attempt import AttemptConfig
    from sbgrasp.sim.camera import CameraConfig
    from sbgrasp.sim.cell import CellConfig, default_physics
    from sbgrasp.sim.gripper import GripperConfig
    from sbgrasp.sim.realism import resolve_realism

    base = CellConfig()
    cam = base.camera
    if protocol.camera:
        cam = CameraConfig.from_dict({**cam.to_dict(), **protocol.camera})
    cfg = dataclasses.replace(
        base,
        physics=dataclasses.replace(default_physics(), **protocol.physics),
        gripper=GripperConfig(**{**dataclasses.asdict(base.gripper), **protocol.gripper}),
        attempt=AttemptConfig(**{**base.attempt.to_dict(), **protocol.attempt}),
        camera=cam,
        realism=resolve_realism(protocol.realism),
    )
    kw = dict(noise=protocol.noise, cell_config=cfg, with_segmentation=True,
              render_mode="rgb_array" if render else None)
    if protocol.kind == "isolated":
        return IsolatedGraspEnv(objects=protocol.objects, max_attempts=protocol.attempts_per_trial, **kw)
    return ClutterGraspEnv(objects=protocol.objects, num_objects=protocol.num_objects, layout=protocol.layout,
                           max_attempts=protocol.max_attempts, **kw)


def _plan(genv, row):
    """The grasp of ``row`` planned in the attempt's own IK stream (the plan ``step`` makes)."""
    cell = genv.grasp_cell
    g = genv.to_world(row)
    return cell.plan(g, cell.scene_target(g.object_id))


def _choose(genv, grasps: np.ndarray, protocol: Protocol):
    """(row, rank, plan): the grasp to execute, its rank and its plan: the best, or the best
    reachable among the first candidates (see the module docstring for the IK streams)."""
    from sbgrasp.sim.grasp_cell import REACHABILITY_IK_SEED

    if protocol.select == "top":
        return grasps[0], 0, _plan(genv, grasps[0])
    cell = genv.grasp_cell
    for i, row in enumerate(grasps[: protocol.max_candidates]):
        g = genv.to_world(row)
        target = cell.scene_target(g.object_id)
        plan = cell.plan(g, target, ik_seed=REACHABILITY_IK_SEED)
        if not plan.reachable:
            continue
        if plan.restarts_drawn:  # the attempt's stream may solve it another way (or not at all)
            plan = cell.plan(g, target)
        return row, i, plan
    return grasps[0], 0, _plan(genv, grasps[0])  # none reachable: the attempt reports `unreachable`


def rotation_distance_rad(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle between two parallel-jaw hand rotations (radians); the finger-swapped hand
    (rotation by pi about the approach) counts as the same grasp."""
    best = np.pi
    for R in (Rb, Rb @ np.diag([1.0, -1.0, -1.0])):
        c = (np.trace(Ra.T @ R) - 1.0) / 2.0
        best = min(best, float(np.arccos(np.clip(c, -1.0, 1.0))))
    return best


def repeats_failure(genv, row: np.ndarray, failed: list, protocol: Protocol) -> bool:
    """Whether grasp ``row`` (action frame) lies within the protocol's repeat distance and angle of
    one of ``failed`` (world-frame Grasps already failed on this scene state)."""
    if not failed:
        return False
    g = genv.to_world(row)
    max_angle = np.deg2rad(protocol.repeat_angle_deg)
    return any(np.linalg.norm(g.translation - f.translation) <= protocol.repeat_distance_m
               and rotation_distance_rad(g.rotation, f.rotation) <= max_angle for f in failed)


def _attribute_into(rec: AttemptRecord, attribution, inp: DetectorInput) -> None:
    """Whether the ``attribution`` detector (physics-oracle) confirms a grasp on the pre-attempt
    state ``inp`` (with ground truth and probe), written into ``rec``."""
    t0 = time.perf_counter()
    attribution.detect(inp)
    stats = attribution.last_stats or {}
    found = stats.get("confirmed", 0) > 0
    rec.attribution = "detector" if found else "cell"
    rec.attribution_rehearsals = int(stats.get("rehearsals", 0))
    rec.attribution_s = time.perf_counter() - t0


def run_trial(env, detector, protocol: Protocol, spec: TrialSpec, *, recorder=None,
              on_attempt=None, attribution=None) -> tuple[list[dict], dict]:
    """Run one trial; returns (attempt rows, trial row). ``on_attempt(row)`` streams rows as they happen.

    ``attribution``: a rehearsing privileged detector (``physics-oracle``); after each failed
    attempt it searches the pre-attempt scene state, and the row records whether a succeeding
    grasp existed there ("detector": the detector's choice failed) or not ("cell").
    """
    started_at = time.time()
    t_start = time.perf_counter()
    genv = env.unwrapped
    cell = genv.grasp_cell
    options = {"object": spec.object_name, "pose_index": spec.pose_index} if spec.kind == "isolated" else None
    t0 = time.perf_counter()
    world = cell.cell.world
    steps0 = world.steps_total
    obs, info = env.reset(seed=spec.seed, options=options)
    reset_s = time.perf_counter() - t0
    scene_sim_s = (world.steps_total - steps0) * world.physics.dt_s
    placed = [o.name for o in cell.scene.objects]
    catalogue = cell.catalogue
    rows: list[dict] = []
    lo, hi = cell.workspace_box()
    privileged = bool(getattr(detector, "privileged", False))
    rehearses = privileged and bool(getattr(detector, "rehearses", False))
    attributing = attribution is not None and not rehearses
    failed_here: list = []  # world-frame grasps that failed on the current scene state
    consecutive_failures = 0
    end_reason = "max_attempts"

    def emit(rec: AttemptRecord) -> None:
        row = rec.to_dict()
        rows.append(row)
        if on_attempt:
            on_attempt(row)

    for attempt in range(genv.max_attempts):
        t0 = time.perf_counter()
        truth = cell.privileged_objects() if (privileged or attributing) else []
        probe = genv.probe() if (rehearses or attributing) else None
        inp = DetectorInput.from_observation(
            obs, workspace_min_m=lo, workspace_max_m=hi, trial=spec.index, attempt=attempt,
            privileged=truth if privileged else [], probe=probe if rehearses else None)
        grasps = detector.detect(inp)
        detect_s = time.perf_counter() - t0
        stats = getattr(detector, "last_stats", None)
        render_s = float(cell.last_frame.render_time_s) if cell.last_frame is not None else 0.0
        rec = AttemptRecord(trial=spec.index, seed=spec.seed, kind=spec.kind, attempt=attempt,
                            candidates=int(len(grasps)))
        if stats:
            rec.detector_stats = stats
        skipped = 0
        if protocol.skip_repeated_failures and failed_here and len(grasps):
            keep = np.array([not repeats_failure(genv, g, failed_here, protocol) for g in grasps], dtype=bool)
            skipped = int((~keep).sum())
            grasps = grasps[keep]
        rec.skipped_repeats = skipped
        if len(grasps) == 0:
            target = spec.object_name if spec.kind == "isolated" else None
            rec.target_object = target
            rec.scale_class = catalogue.get(target).scale_class if target else None
            rec.outcome, rec.success, rec.lifted_object = Outcome.NO_GRASP, False, None
            rec.grasp, rec.grasp_width_m = None, None
            rec.grasp_rank = None
            rec.timings_s = {"detect": detect_s, "render": render_s}
            rec.sim_time_s = 0.0
            rec.detail = "every candidate repeats a failed grasp" if skipped else ""
            if attributing:  # a failed attempt too: did a grasp that succeeds exist on this state?
                _attribute_into(rec, attribution, dataclasses.replace(inp, privileged=truth, probe=probe))
            cell.record_no_grasp()
            emit(rec)
            if spec.kind == "clutter":
                end_reason = "no_grasp"
                break  # the detector has nothing more to offer for this scene
            obs = genv.observation(cell.observe())
            continue
        t0 = time.perf_counter()
        chosen, rank, plan = _choose(genv, grasps, protocol)
        select_s = time.perf_counter() - t0
        if spec.kind == "isolated":
            target = spec.object_name
        else:
            target = cell.nearest_object(plan.grasp_world.translation)
        g_world_grasp = plan.grasp_world
        g_world = g_world_grasp.to_array()
        if recorder is not None:
            recorder.begin_attempt(genv, g_world)
        report = cell.execute(plan, finish_motion=recorder is not None)
        terminated, truncated = genv.episode_end()
        success = report.outcome == Outcome.SUCCESS
        consecutive_failures = 0 if success else consecutive_failures + 1
        ends = (terminated or truncated or (protocol.max_consecutive_failures is not None and spec.kind == "clutter"
                                            and consecutive_failures >= protocol.max_consecutive_failures))
        if not ends:  # the next attempt's observation (none is rendered after the last attempt)
            obs = genv.observation(cell.observe())
        if recorder is not None:
            recorder.end_attempt(report.outcome)
        lifted = report.lifted_name
        if success and lifted:
            target = lifted
        timings = {"detect": detect_s, "render": render_s, "select": select_s}
        timings.update({k: float(v) for k, v in report.result.timings_s.items()})
        disturbance = [[name, round(d, 6)] for name, d in report.disturbance]
        rec.target_object = target
        rec.scale_class = catalogue.get(target).scale_class if target else None
        rec.outcome, rec.success, rec.lifted_object = report.outcome, success, lifted
        rec.grasp, rec.grasp_frame = [float(x) for x in g_world], "world"
        rec.grasp_width_m, rec.grasp_rank = float(g_world[1]), rank
        if plan.executed_grasp is not None:  # realism: where the arm went instead
            rec.executed_grasp = [float(x) for x in plan.executed_grasp.to_array()]
        rec.fallen, rec.detail = list(report.fallen), report.result.detail
        rec.max_disturbance_m = float(max((d for _, d in disturbance), default=0.0))
        rec.objects_moved = int(sum(d > protocol.repeat_distance_m for _, d in disturbance))
        rec.disturbance_m = disturbance
        rec.timings_s, rec.sim_time_s = timings, float(report.result.sim_time_s)
        rec.sim_phases_s = {k: float(v) for k, v in report.result.sim_phases_s.items()}
        success = rec.success
        if attributing and not success:
            _attribute_into(rec, attribution, dataclasses.replace(inp, privileged=truth, probe=probe))
        emit(rec)
        # the scene state changed (an object left or moved): earlier failures no longer repeat
        if success or rec.fallen or rec.objects_moved > 0:
            failed_here = []
        else:
            failed_here.append(g_world_grasp)
        if terminated or truncated:  # an isolated trial also terminates when its attempts are used
            if report.cleared:
                end_reason = "cleared"
            break
        if (protocol.max_consecutive_failures is not None and spec.kind == "clutter"
                and consecutive_failures >= protocol.max_consecutive_failures):
            end_reason = "consecutive_failures"
            break
    removed = list(cell.removed)
    trial = TrialRecord(
        trial=spec.index, seed=spec.seed, kind=spec.kind, status="done", error=None, retries=0,
        objects=placed, objects_placed=len(placed), removed=removed, objects_removed=len(removed),
        attempts=len(rows), successes=sum(r["success"] for r in rows), end_reason=end_reason,
        wall_s=time.perf_counter() - t_start, reset_s=reset_s, scene_sim_s=round(scene_sim_s, 9),
        pose_index=spec.pose_index,
        object=spec.object_name, scene_removed_while_settling=cell.scene.manifest.removed,
        video=recorder.path if recorder is not None and recorder.path else None, started_at=started_at,
        worker_pid=os.getpid(),
    )
    return rows, trial.to_dict()

"""One trial of a protocol in one environment: observe, detect, pick a grasp, attempt, record.

Used by every backend (in-process, worker processes, Ray), so results are the
same whatever runs them. Rows follow the schema in :mod:`sbgrasp.trials.results`.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from sbgrasp.detectors.base import DetectorInput
from sbgrasp.trials.protocol import Protocol, TrialSpec


def make_env(protocol: Protocol, render: bool = False):
    """The gymnasium environment a protocol runs in (settings from the protocol only)."""
    import dataclasses

    from sbgrasp.envs.grasp_env import ClutterGraspEnv, IsolatedGraspEnv
    from sbgrasp.sim.attempt import AttemptConfig
    from sbgrasp.sim.camera import CameraConfig
    from sbgrasp.sim.cell import CellConfig, default_physics
    from sbgrasp.sim.gripper import GripperConfig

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
    )
    kw = dict(noise=protocol.noise, cell_config=cfg, with_segmentation=True,
              render_mode="rgb_array" if render else None)
    if protocol.kind == "isolated":
        return IsolatedGraspEnv(objects=protocol.objects, max_attempts=protocol.attempts_per_trial, **kw)
    return ClutterGraspEnv(objects=protocol.objects, num_objects=protocol.num_objects, layout=protocol.layout,
                           max_attempts=protocol.max_attempts, **kw)


def _choose(env, grasps: np.ndarray, protocol: Protocol) -> tuple[np.ndarray, int]:
    """The grasp to execute and its rank: the best, or the best reachable among the first candidates."""
    if protocol.select == "top":
        return grasps[0], 0
    for i, row in enumerate(grasps[: protocol.max_candidates]):
        if env.unwrapped.is_reachable(row):
            return row, i
    return grasps[0], 0  # none reachable: the attempt reports `unreachable`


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


def _attribute(attribution, inp: DetectorInput) -> dict:
    """Whether the ``attribution`` detector (physics-oracle) confirms a grasp on the pre-attempt state."""
    t0 = time.perf_counter()
    attribution.detect(inp)
    stats = attribution.last_stats or {}
    found = stats.get("confirmed", 0) > 0
    return {"attribution": "detector" if found else "cell",
            "attribution_rehearsals": int(stats.get("rehearsals", 0)),
            "attribution_s": time.perf_counter() - t0}


def run_trial(env, detector, protocol: Protocol, spec: TrialSpec, *, recorder=None,
              on_attempt=None, attribution=None) -> tuple[list[dict], dict]:
    """Run one trial; returns (attempt rows, trial row). ``on_attempt(row)`` streams rows as they happen.

    ``attribution``: a rehearsing privileged detector (``physics-oracle``); after each failed
    attempt it searches the pre-attempt scene state, and the row records whether a succeeding
    grasp existed there ("detector": the detector's choice failed) or not ("cell").
    """
    t_start = time.perf_counter()
    genv = env.unwrapped
    options = {"object": spec.object_name, "pose_index": spec.pose_index} if spec.kind == "isolated" else None
    t0 = time.perf_counter()
    obs, info = env.reset(seed=spec.seed, options=options)
    reset_s = time.perf_counter() - t0
    placed = [o.name for o in genv.scene.objects]
    catalogue = genv.builder.catalogue
    rows: list[dict] = []
    lo, hi = genv.workspace_box()
    privileged = bool(getattr(detector, "privileged", False))
    rehearses = privileged and bool(getattr(detector, "rehearses", False))
    attributing = attribution is not None and not rehearses
    failed_here: list = []  # world-frame grasps that failed on the current scene state
    consecutive_failures = 0
    end_reason = "max_attempts"
    for attempt in range(genv.max_attempts):
        t0 = time.perf_counter()
        truth = genv.privileged_objects() if (privileged or attributing) else []
        probe = genv.probe() if (rehearses or attributing) else None
        inp = DetectorInput.from_observation(
            obs, workspace_min_m=lo, workspace_max_m=hi, trial=spec.index, attempt=attempt,
            privileged=truth if privileged else [], probe=probe if rehearses else None)
        grasps = detector.detect(inp)
        detect_s = time.perf_counter() - t0
        stats = getattr(detector, "last_stats", None)
        render_s = float(genv.last_render_s)
        row = {"trial": spec.index, "seed": spec.seed, "kind": spec.kind, "attempt": attempt,
               "candidates": int(len(grasps))}
        if stats:
            row["detector_stats"] = stats
        skipped = 0
        if protocol.skip_repeated_failures and failed_here and len(grasps):
            keep = np.array([not repeats_failure(genv, g, failed_here, protocol) for g in grasps], dtype=bool)
            skipped = int((~keep).sum())
            grasps = grasps[keep]
        row["skipped_repeats"] = skipped
        if len(grasps) == 0:
            target = spec.object_name if spec.kind == "isolated" else None
            row.update(target_object=target, scale_class=catalogue.get(target).scale_class if target else None,
                       outcome="no_grasp", success=False, lifted_object=None, grasp=None, grasp_width_m=None,
                       grasp_rank=None, timings_s={"detect": detect_s, "render": render_s}, sim_time_s=0.0,
                       detail="every candidate repeats a failed grasp" if skipped else "")
            rows.append(row)
            if on_attempt:
                on_attempt(row)
            if spec.kind == "clutter":
                end_reason = "no_grasp"
                break  # the detector has nothing more to offer for this scene
            obs = genv.observe()
            continue
        t0 = time.perf_counter()
        chosen, rank = _choose(env, grasps, protocol)
        select_s = time.perf_counter() - t0
        if spec.kind == "isolated":
            target = spec.object_name
        else:
            target = genv.nearest_object(chosen)
        g_world_grasp = genv.to_world(chosen)
        g_world = g_world_grasp.to_array()
        if recorder is not None:
            recorder.begin_attempt(genv, g_world)
        obs, reward, terminated, truncated, info = env.step(chosen)
        if recorder is not None:
            recorder.end_attempt(info["outcome"])
        lifted = info["lifted_object"]
        if info["outcome"] == "success" and lifted:
            target = lifted
        timings = {"detect": detect_s, "render": render_s, "select": select_s}
        timings.update({k: float(v) for k, v in genv.last_attempt.timings_s.items()})
        disturbance = info.get("disturbance_m", [])
        row.update(target_object=target, scale_class=catalogue.get(target).scale_class if target else None,
                   outcome=info["outcome"], success=info["outcome"] == "success", lifted_object=lifted,
                   grasp=[float(x) for x in g_world], grasp_frame="world", grasp_width_m=float(g_world[1]),
                   grasp_rank=rank, fallen=info.get("fallen", []), detail=info.get("detail", ""),
                   max_disturbance_m=float(info.get("max_disturbance_m", 0.0)),
                   objects_moved=int(sum(d > protocol.repeat_distance_m for _, d in disturbance)),
                   disturbance_m=disturbance, timings_s=timings, sim_time_s=float(info.get("sim_time_s", 0.0)))
        success = row["success"]
        if attributing and not success:
            row.update(_attribute(attribution, dataclasses.replace(inp, privileged=truth, probe=probe)))
        rows.append(row)
        if on_attempt:
            on_attempt(row)
        # the scene state changed (an object left or moved): earlier failures no longer repeat
        if success or row["fallen"] or row["objects_moved"] > 0:
            failed_here = []
        else:
            failed_here.append(g_world_grasp)
        consecutive_failures = 0 if success else consecutive_failures + 1
        if terminated or truncated:  # an isolated trial also terminates when its attempts are used
            if not info["objects_remaining"]:
                end_reason = "cleared"
            break
        if (protocol.max_consecutive_failures is not None and spec.kind == "clutter"
                and consecutive_failures >= protocol.max_consecutive_failures):
            end_reason = "consecutive_failures"
            break
    removed = list(genv.removed)
    trial_row = {
        "trial": spec.index, "seed": spec.seed, "kind": spec.kind, "status": "done", "error": None, "retries": 0,
        "objects": placed, "objects_placed": len(placed), "removed": removed, "objects_removed": len(removed),
        "attempts": len(rows), "successes": sum(r["success"] for r in rows), "end_reason": end_reason,
        "wall_s": time.perf_counter() - t_start, "reset_s": reset_s, "pose_index": spec.pose_index,
        "object": spec.object_name, "scene_removed_while_settling": genv.scene.manifest.removed,
        "video": recorder.path if recorder is not None and recorder.path else None,
    }
    return rows, trial_row


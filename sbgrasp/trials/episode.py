"""One trial of a protocol in one environment: observe, detect, pick a grasp, attempt, record.

Used by every backend (in-process, worker processes, Ray), so results are the
same whatever runs them. Rows follow the schema in :mod:`sbgrasp.trials.results`.
"""

from __future__ import annotations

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


def run_trial(env, detector, protocol: Protocol, spec: TrialSpec, *, recorder=None,
              on_attempt=None) -> tuple[list[dict], dict]:
    """Run one trial; returns (attempt rows, trial row). ``on_attempt(row)`` streams rows as they happen."""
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
    for attempt in range(genv.max_attempts):
        t0 = time.perf_counter()
        inp = DetectorInput.from_observation(
            obs, workspace_min_m=lo, workspace_max_m=hi, trial=spec.index, attempt=attempt,
            privileged=genv.privileged_objects() if privileged else [])
        grasps = detector.detect(inp)
        detect_s = time.perf_counter() - t0
        render_s = float(getattr(genv, "_last_frame").render_time_s)
        row = {"trial": spec.index, "seed": spec.seed, "kind": spec.kind, "attempt": attempt,
               "candidates": int(len(grasps))}
        if len(grasps) == 0:
            target = spec.object_name if spec.kind == "isolated" else None
            row.update(target_object=target, scale_class=catalogue.get(target).scale_class if target else None,
                       outcome="no_grasp", success=False, lifted_object=None, grasp=None, grasp_width_m=None,
                       grasp_rank=None, timings_s={"detect": detect_s, "render": render_s}, sim_time_s=0.0)
            rows.append(row)
            if on_attempt:
                on_attempt(row)
            if spec.kind == "clutter":
                break  # the detector has nothing more to offer for this scene
            obs = genv._observe()
            continue
        t0 = time.perf_counter()
        chosen, rank = _choose(env, grasps, protocol)
        select_s = time.perf_counter() - t0
        if spec.kind == "isolated":
            target = spec.object_name
        else:
            target = genv.nearest_object(chosen)
        g_world = genv.to_world(chosen).to_array()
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
        row.update(target_object=target, scale_class=catalogue.get(target).scale_class if target else None,
                   outcome=info["outcome"], success=info["outcome"] == "success", lifted_object=lifted,
                   grasp=[float(x) for x in g_world], grasp_frame="world", grasp_width_m=float(g_world[1]),
                   grasp_rank=rank, fallen=info.get("fallen", []), detail=info.get("detail", ""),
                   timings_s=timings, sim_time_s=float(info.get("sim_time_s", 0.0)))
        rows.append(row)
        if on_attempt:
            on_attempt(row)
        if terminated or truncated:
            break
    removed = list(genv.removed)
    trial_row = {
        "trial": spec.index, "seed": spec.seed, "kind": spec.kind, "status": "done", "error": None, "retries": 0,
        "objects": placed, "objects_placed": len(placed), "removed": removed, "objects_removed": len(removed),
        "attempts": len(rows), "successes": sum(r["success"] for r in rows),
        "wall_s": time.perf_counter() - t_start, "reset_s": reset_s, "pose_index": spec.pose_index,
        "object": spec.object_name, "scene_removed_while_settling": genv.scene.manifest.removed,
        "video": recorder.path if recorder is not None and recorder.path else None,
    }
    return rows, trial_row

"""Simulator speed and memory: physics steps/s, render time per renderer, one isolated attempt,
one clutter scene (split into settle, render, IK/motion, lift/hold), resident memory over resets.

Run: python benchmarks/bench_sim.py [--resets 300] [--json OUT]
Prints measurements; goals (README): isolated trial < 1.5 s, 6-object clutter scene with
8 attempts < 10 s, on one core, detector excluded; memory flat over hundreds of resets.
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def oracle_grasp(env):
    """The oracle detector's best reachable grasp (camera frame) for the current observation."""
    from sbgrasp.detectors.base import DetectorInput
    from sbgrasp.detectors.oracle import OracleDetector

    genv = env.unwrapped
    lo, hi = genv.workspace_box()
    inp = DetectorInput.from_observation(genv._observe(), workspace_min_m=lo, workspace_max_m=hi,
                                         privileged=genv.privileged_objects())
    grasps = OracleDetector().detect(inp)
    for row in grasps[:10]:
        if genv.is_reachable(row):
            return row
    return grasps[0] if len(grasps) else None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--resets", type=int, default=300)
    ap.add_argument("--json")
    args = ap.parse_args()
    import gymnasium as gym

    import sbgrasp  # noqa: F401  (registers the envs)
    from sbgrasp.sim.cell import Cell

    out: dict = {}
    # --- physics steps per second: the cell alone and with a 6-object pile
    env = gym.make("sbgrasp/ClutterGrasp-v0", num_objects=6)
    genv = env.unwrapped
    env.reset(seed=1)
    world = genv.cell.world
    genv.cell.arm.hold(genv.cell.q_home)
    n = 2000
    t0 = time.perf_counter()
    world.step(n)
    out["physics_steps_per_s_6_objects"] = n / (time.perf_counter() - t0)
    # --- render per renderer (the env's own renderer; TinyRenderer in a separate cell)
    cam = genv.cell.camera
    times = []
    for k in range(5):
        times.append(cam.render(np.random.default_rng(k)).render_time_s)
    out[f"render_s_{cam.renderer}_{cam.config.intrinsics.width}x{cam.config.intrinsics.height}"] = float(np.median(times))
    env.close()
    from sbgrasp.sim.camera import CameraConfig
    from sbgrasp.sim.cell import CellConfig

    tiny = Cell(CellConfig(camera=CameraConfig(renderer="tiny")))
    times = [tiny.camera.render(np.random.default_rng(k)).render_time_s for k in range(5)]
    out["render_s_tiny_640x360"] = float(np.median(times))
    tiny.close()

    # --- one isolated trial: reset (settle) + render + one attempt
    env = gym.make("sbgrasp/IsolatedGrasp-v0")
    genv = env.unwrapped
    rows = []
    for seed, name in enumerate(["dice", "large_marker", "fork", "plastic_nut"]):
        if name not in genv.builder.catalogue:
            continue
        t0 = time.perf_counter()
        env.reset(seed=seed, options={"object": name, "pose_index": 0})
        t_reset = time.perf_counter() - t0
        g = oracle_grasp(env)  # detector time excluded below
        t1 = time.perf_counter()
        obs = genv._observe()
        t_render = time.perf_counter() - t1
        t2 = time.perf_counter()
        _, _, _, _, info = env.step(g)
        t_attempt = time.perf_counter() - t2
        rows.append({"object": name, "reset_settle_s": t_reset, "render_s": t_render, "attempt_s": t_attempt,
                     "outcome": info["outcome"], "phases_s": genv.last_attempt.timings_s,
                     "total_s": t_reset + t_render + t_attempt})
    out["isolated_trials"] = rows
    out["isolated_trial_mean_s"] = float(np.mean([r["total_s"] for r in rows]))
    env.close()

    # --- one 6-object clutter scene with up to 8 attempts (oracle grasps, detection excluded)
    env = gym.make("sbgrasp/ClutterGrasp-v0", num_objects=6)
    genv = env.unwrapped
    t0 = time.perf_counter()
    env.reset(seed=7)
    split = {"settle_s": time.perf_counter() - t0, "render_s": 0.0, "ik_motion_s": 0.0, "lift_hold_s": 0.0,
             "grip_s": 0.0}
    outcomes = []
    for _ in range(8):
        g = oracle_grasp(env)
        if g is None:
            break
        t1 = time.perf_counter()
        obs = genv._observe()
        split["render_s"] += time.perf_counter() - t1
        _, _, term, trunc, info = env.step(g)
        ph = genv.last_attempt.timings_s
        split["ik_motion_s"] += ph.get("ik", 0) + ph.get("motion", 0)
        split["lift_hold_s"] += ph.get("lift", 0)
        split["grip_s"] += ph.get("grip", 0)
        outcomes.append(info["outcome"])
        if term or trunc:
            break
    split["total_s"] = sum(split.values())
    split["attempts"] = len(outcomes)
    split["outcomes"] = outcomes
    out["clutter_scene"] = split
    env.close()

    # --- memory over resets
    env = gym.make("sbgrasp/ClutterGrasp-v0", num_objects=6)
    mem = {}
    for i in range(1, args.resets + 1):
        env.reset(seed=i)
        if i in (10, args.resets):
            mem[f"rss_mb_after_{i}_resets"] = rss_mb()
    env.close()
    out["memory"] = mem

    print(json.dumps(out, indent=1, default=float))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1, default=float)


if __name__ == "__main__":
    main()

"""The floor of a trial: how close the harness runs to the physics and rendering it cannot avoid.

For the first trials of the shipped isolated and clutter protocols (antipodal detector, one
process, one core) it counts the simulated steps and rendered camera frames each trial needs,
times every engine step and every frame on its own (``World.step_wall_s``,
``World.render_wall_s``: wall time inside ``stepSimulation`` / ``getCameraImage``), and prints

- per trial: steps, frames, wall time without the detector, and the floor: the sum of the times
  of its steps and frames, each timed alone (the mean per step and per frame is printed too);
- the ratio harness / floor (goal: at most 1.3), and where the rest goes (IK and planning,
  noise, scene builds, the Python around each step);
- the wall time of an isolated trial (goal: at most 0.35 s) and of a clutter scene of 8 attempts
  (goal: at most 6 s; scenes that end sooner count as their time per attempt x 8), detector
  excluded, and the simulated seconds per attempt (the attempts' ``sim_time_s``);
- the time of one step in a resting scene (the arm holding, nothing moving) for reference.

Run: python benchmarks/bench_floor.py [--isolated 20] [--clutter 3] [--legacy] [--json OUT]
(``--legacy``: the same trials again with the attempt timing and physics before the shorter hold,
bin release and sleeping, and the ratios of the two.)
Run it on an otherwise idle machine (each figure is one process on one core).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path


def _run(kind: str, n: int, detector: str, legacy: bool = False) -> dict:
    import dataclasses

    from sbgrasp.catalogue import load_catalogue
    from sbgrasp.detectors.registry import load_detector
    from sbgrasp.sim.attempt import AttemptConfig
    from sbgrasp.trials.episode import make_env, run_trial
    from sbgrasp.trials.protocol import resolve_protocol, trial_list

    proto = resolve_protocol(kind)
    if legacy:  # the attempt timing and physics before the shorter hold, bin release and sleeping
        proto = dataclasses.replace(proto, attempt={**proto.attempt, **AttemptConfig.LEGACY_TIMING},
                                    physics={**proto.physics, "sleep_threshold": 0.0})
    specs = trial_list(proto, load_catalogue(), n + 1)
    env = make_env(proto)
    det = load_detector(detector)
    world = env.unwrapped.grasp_cell.cell.world
    run_trial(env, det, proto, specs[0])  # warm-up trial (first-call costs), not counted
    trials = []
    for spec in specs[1:]:
        s0, f0, sw0, rw0 = world.steps_total, world.frames_total, world.step_wall_s, world.render_wall_s
        t0 = time.perf_counter()
        rows, trial = run_trial(env, det, proto, spec)
        wall = time.perf_counter() - t0
        detect = sum(float(r["timings_s"].get("detect", 0.0)) for r in rows)
        phases: dict[str, float] = {}
        for r in rows:
            for k, v in r["timings_s"].items():
                phases[k] = phases.get(k, 0.0) + float(v)
        trials.append({"trial": spec.index, "attempts": len(rows), "objects": trial["objects_placed"],
                       "outcomes": [r["outcome"] for r in rows],
                       "steps": world.steps_total - s0, "frames": world.frames_total - f0,
                       "step_s": world.step_wall_s - sw0, "render_s": world.render_wall_s - rw0,
                       "wall_s": wall, "detect_s": detect, "reset_s": float(trial["reset_s"]), "phases_s": phases,
                       "sim_s": sum(float(r.get("sim_time_s") or 0.0) for r in rows)})
    # one step in a resting scene: the last trial's scene rebuilt, the arm holding at home
    env.unwrapped.grasp_cell.reset_isolated(specs[1].object_name, specs[1].pose_index, specs[1].seed) \
        if kind == "isolated" else env.reset(seed=specs[1].seed)
    t0 = time.perf_counter()
    world.step(480)
    resting_step_s = (time.perf_counter() - t0) / 480
    env.close()
    steps = sum(t["steps"] for t in trials)
    frames = sum(t["frames"] for t in trials)
    step_s = sum(t["step_s"] for t in trials) / max(steps, 1)
    frame_s = sum(t["render_s"] for t in trials) / max(frames, 1)
    harness = [t["wall_s"] - t["detect_s"] for t in trials]
    floor = [t["step_s"] + t["render_s"] for t in trials]  # each trial's own engine and render time
    return {"kind": kind, "detector": detector, "legacy": legacy, "trials": trials, "one_step_s": step_s, "one_frame_s": frame_s,
            "resting_step_s": resting_step_s, "steps_per_trial": steps / len(trials),
            "frames_per_trial": frames / len(trials),
            "harness_s_per_trial": sum(harness) / len(trials), "floor_s_per_trial": sum(floor) / len(trials),
            "ratio_to_floor": sum(harness) / max(sum(floor), 1e-9),
            "median_harness_s": statistics.median(harness),
            "sim_s_per_attempt": sum(t["sim_s"] for t in trials) / max(1, sum(t["attempts"] for t in trials)),
            "harness_s_per_attempt": sum(harness) / max(1, sum(t["attempts"] for t in trials))}


def _print(res: dict) -> None:
    kind = res["kind"]
    print(f"\n{kind}{' (legacy timing)' if res['legacy'] else ''}: {len(res['trials'])} trials, detector "
          f"{res['detector']} (excluded from the times)")
    print(f"  {'trial':>5} {'att':>3} {'steps':>6} {'frames':>6} {'harness s':>9} {'floor s':>8} {'ratio':>6}  outcomes")
    for t in res["trials"]:
        h = t["wall_s"] - t["detect_s"]
        f = t["step_s"] + t["render_s"]
        print(f"  {t['trial']:>5} {t['attempts']:>3} {t['steps']:>6} {t['frames']:>6} {h:9.3f} {f:8.3f} {h / f:6.2f}  "
              f"{' '.join(t['outcomes'])}")
    print(f"  one step {res['one_step_s'] * 1e3:.3f} ms (in the trials), {res['resting_step_s'] * 1e3:.3f} ms "
          f"(resting scene); one frame {res['one_frame_s'] * 1e3:.1f} ms")
    print(f"  per trial: {res['steps_per_trial']:.0f} steps, {res['frames_per_trial']:.1f} frames; harness "
          f"{res['harness_s_per_trial']:.3f} s, floor {res['floor_s_per_trial']:.3f} s, "
          f"ratio {res['ratio_to_floor']:.2f} (goal <= 1.3)")
    phases: dict[str, float] = {}
    for t in res["trials"]:
        for k, v in t["phases_s"].items():
            if k != "detect":
                phases[k] = phases.get(k, 0.0) + v
        phases["reset"] = phases.get("reset", 0.0) + t["reset_s"]
    n = len(res["trials"])
    print(f"  simulated {res['sim_s_per_attempt']:.3f} s and wall {res['harness_s_per_attempt']:.3f} s per attempt")
    print("  wall per trial by phase: " + ", ".join(f"{k} {v / n:.3f} s" for k, v in
                                                   sorted(phases.items(), key=lambda kv: -kv[1])))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--isolated", type=int, default=20, help="isolated trials timed (after one warm-up)")
    ap.add_argument("--clutter", type=int, default=3, help="clutter scenes timed (after one warm-up)")
    ap.add_argument("--detector", default="antipodal")
    ap.add_argument("--legacy", action="store_true",
                    help="also run the same trials with the legacy attempt timing and no sleeping, and print the ratio")
    ap.add_argument("--json", help="write the measurements here")
    args = ap.parse_args()
    out = {}
    for kind, n in (("isolated", args.isolated), ("clutter", args.clutter)):
        if n <= 0:
            continue
        out[kind] = _run(kind, n, args.detector)
        _print(out[kind])
        if args.legacy:
            out[kind + "_legacy"] = _run(kind, n, args.detector, legacy=True)
            _print(out[kind + "_legacy"])
    print()
    if "isolated" in out:
        print(f"isolated trial, detector excluded: {out['isolated']['harness_s_per_trial']:.3f} s (goal <= 0.35 s)")
    if "clutter" in out:
        c = out["clutter"]
        eight = [t for t in c["trials"] if t["attempts"] == 8]
        per8 = (sum(t["wall_s"] - t["detect_s"] for t in eight) / len(eight)) if eight else None
        print(f"clutter scene, detector excluded: {c['harness_s_per_trial']:.3f} s mean over "
              f"{len(c['trials'])} scenes ({c['trials'][0]['objects']}+ objects); scenes of 8 attempts: "
              + (f"{per8:.3f} s" if per8 is not None else "none in this sample")
              + f"; 8 x the time per attempt: {8 * c['harness_s_per_attempt']:.3f} s (goal <= 6 s)")
    for k, r in out.items():
        print(f"{k}: harness / floor = {r['ratio_to_floor']:.2f} (goal <= 1.3)")
    for kind in ("isolated", "clutter"):
        if kind in out and kind + "_legacy" in out:
            new, old = out[kind], out[kind + "_legacy"]
            print(f"{kind}: legacy / current wall per attempt = "
                  f"{old['harness_s_per_attempt'] / new['harness_s_per_attempt']:.2f}, simulated "
                  f"{old['sim_s_per_attempt'] / new['sim_s_per_attempt']:.2f} (same trials, this run)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

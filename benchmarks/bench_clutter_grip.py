"""Why grasps slip in clutter: outcomes of one detector on the same clutter scenes under several
gripper / attempt settings (grip force, lift time), all else equal.

Run: python benchmarks/bench_clutter_grip.py [--detector oracle] [--scenes 6] [--seed 2022]
         [--setting force=40,lift=0.5 --setting force=120,lift=0.5 ...]
Prints, per setting, attempts, successes, slipped / collision / empty counts, SR, SCR and the
wall time per attempt. The default scenes are those of ``benchmarks/protocols/clutter.json``
(seed 2022, the tuning protocol); the shipped protocols with other seeds judge the result.
This is the measurement behind the cell's grip settings (README, "The cell's ceiling").
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sbgrasp.detectors.registry import load_detector  # noqa: E402
from sbgrasp.trials.episode import make_env, run_trial  # noqa: E402
from sbgrasp.trials.protocol import resolve_protocol, trial_list  # noqa: E402

# the cell before (40 N, 100 iterations) and after (80 N, 150 iterations), and the neighbours tried
DEFAULT_SETTINGS = ["force=40,iters=100", "force=80,iters=100", "force=120,iters=100", "force=80,iters=150"]


def parse_setting(text: str) -> dict:
    """``force=N,contact=N,iters=K,lift=S`` -> protocol overrides (holding force N, force while
    closing N, solver iterations, lift time s)."""
    out: dict = {"gripper": {}, "attempt": {}, "physics": {}}
    for item in text.split(","):
        key, _, value = item.partition("=")
        if key == "force":
            out["gripper"]["grip_force_n"] = float(value)
        elif key == "contact":
            out["gripper"]["contact_force_n"] = float(value)
        elif key == "iters":
            out["physics"]["solver_iterations"] = int(value)
        elif key == "lift":
            out["attempt"]["lift_time_s"] = float(value)
        else:
            raise SystemExit(f"unknown setting {key!r} in {text!r} (force, contact, iters, lift)")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detector", default="oracle")
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--seed", type=int, default=2022)
    ap.add_argument("--protocol", default=None, help="clutter protocol JSON (default: clutter.json)")
    ap.add_argument("--setting", action="append", default=None)
    args = ap.parse_args()
    base = resolve_protocol("clutter", args.protocol).with_overrides(scenes=args.scenes, seed=args.seed)
    print(f"{args.detector} on {args.scenes} scenes of {base.name} (seed {args.seed})")
    print(f"{'setting':<22} {'att':>4} {'succ':>4} {'slip':>4} {'coll':>4} {'empty':>5} {'other':>5} "
          f"{'SR':>6} {'SCR':>6} {'s/att':>6}")
    for text in args.setting or DEFAULT_SETTINGS:
        over = parse_setting(text)
        proto = base.with_overrides(gripper={**base.gripper, **over["gripper"]},
                                    attempt={**base.attempt, **over["attempt"]},
                                    physics={**base.physics, **over["physics"]})
        env = make_env(proto)
        det = load_detector(args.detector)
        counts: collections.Counter = collections.Counter()
        placed = removed = 0
        t0 = time.perf_counter()
        try:
            for spec in trial_list(proto, env.unwrapped.builder.catalogue):
                rows, trial = run_trial(env, det, proto, spec)
                counts.update(r["outcome"] for r in rows)
                placed += trial["objects_placed"]
                removed += trial["objects_removed"]
        finally:
            env.close()
        n = sum(counts.values())
        other = n - sum(counts[k] for k in ("success", "slipped", "collision", "empty"))
        print(f"{text:<22} {n:4d} {counts['success']:4d} {counts['slipped']:4d} {counts['collision']:4d} "
              f"{counts['empty']:5d} {other:5d} {counts['success'] / max(n, 1):6.1%} {removed / max(placed, 1):6.1%} "
              f"{(time.perf_counter() - t0) / max(n, 1):6.2f}", flush=True)


if __name__ == "__main__":
    main()

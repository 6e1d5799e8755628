"""The physics oracle's cost: seconds per clutter scene before and after issue 32, same scenes.

For the first ``--scenes`` trials of a dev protocol (clutter by default) it runs each trial twice
in one process, one environment, one core: with the oracle as it was before issue 32 (two
perturbations of every clean success, the antipodal candidates always computed:
``perturbations=2, antipodal_when_needed=false``, exactly the earlier detector) and with the
current defaults. The two runs of a scene alternate which goes first, so a change of machine
load between them spreads over both. It prints, per scene and in the mean:

- wall seconds and CPU seconds (``time.process_time``: what the trial itself computed, less
  sensitive to other jobs on the machine than the wall time) per trial, and the detector's part;
- rehearsals and confirmed grasps per trial (``detector_stats``), attempts and successes;
- whether the two runs made the same attempts: outcome, executed grasp (17 floats, world frame,
  score included; and without the score) and lifted object, attempt by attempt.

Goal (issue 32): a physics-oracle clutter scene in at most 20 s on one worker, with the same
oracle outcomes on the dev protocols. Protocols whose ``split`` is "test" are refused.

The trials run in a child process started the way the trial runner starts its workers (one
BLAS / OpenMP thread, :func:`sbgrasp.core.numerics.child_environment`), so its attempts are
those of ``sbgrasp trials ... --workers 1`` bit for bit and compare with such runs.

Run: python benchmarks/bench_oracle.py [--protocol benchmarks/protocols/clutter.json] [--scenes 3]
     [--before KEY=JSON ...] [--json OUT]
Run it on an otherwise idle machine (each figure is one process on one core).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

_CHILD = "SBGRASP_BENCH_ORACLE_CHILD"


def _rerun_as_trial_process() -> int:
    """Run this benchmark again in a process with a trial worker's environment; its exit status."""
    from sbgrasp.core.numerics import child_environment
    from sbgrasp.trials.backends import _POOLED_THREAD_VARS

    env = {**os.environ, _CHILD: "1"}
    env.update({k: "1" for k in _POOLED_THREAD_VARS if k not in os.environ})
    env.update(child_environment())
    return subprocess.run([sys.executable, os.path.abspath(__file__), *sys.argv[1:]], env=env).returncode

BEFORE = {"perturbations": 2, "antipodal_when_needed": False}  # the oracle before issue 32


def _kwargs(items: list[str] | None) -> dict:
    out = {}
    for item in items or []:
        key, _, value = item.partition("=")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def run_scene(env, protocol, spec, detector) -> dict:
    """One trial with ``detector`` (a loaded detector): wall / CPU seconds and its attempt rows."""
    from sbgrasp.trials.episode import run_trial

    w0, c0 = time.perf_counter(), time.process_time()
    rows, trial = run_trial(env, detector, protocol, spec)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    stats = [r.get("detector_stats") or {} for r in rows]
    return {"trial": spec.index, "wall_s": wall, "cpu_s": cpu,
            "detect_s": sum(float(r["timings_s"].get("detect", 0.0)) for r in rows),
            "attempts": len(rows), "successes": sum(bool(r["success"]) for r in rows),
            "cleared": trial["end_reason"] == "cleared",
            "rehearsals": sum(int(s.get("rehearsals", 0)) for s in stats),
            "confirmed": sum(int(s.get("confirmed", 0)) for s in stats),
            "rows": [{"outcome": r["outcome"], "grasp": r["grasp"], "lifted_object": r["lifted_object"],
                      "target_object": r["target_object"]} for r in rows]}


def same_attempts(a: list[dict], b: list[dict], with_score: bool = True) -> bool:
    """Whether two trials' attempt rows agree in outcome, grasp (score column too if ``with_score``)
    and lifted / target object."""
    if len(a) != len(b):
        return False
    for ra, rb in zip(a, b):
        if (ra["outcome"], ra["lifted_object"], ra["target_object"]) != (rb["outcome"], rb["lifted_object"],
                                                                          rb["target_object"]):
            return False
        ga, gb = ra["grasp"], rb["grasp"]
        if (ga is None) != (gb is None):
            return False
        if ga is not None:
            lo = 0 if with_score else 1
            if not np.allclose(ga[lo:], gb[lo:], rtol=0.0, atol=1e-9):
                return False
    return True


def main() -> None:
    from sbgrasp.catalogue import load_catalogue
    from sbgrasp.detectors.registry import load_detector
    from sbgrasp.trials.episode import make_env
    from sbgrasp.trials.protocol import Protocol, trial_list

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--protocol", default="benchmarks/protocols/clutter.json", help="a dev protocol JSON")
    ap.add_argument("--scenes", type=int, default=3, help="first N trials of the protocol")
    ap.add_argument("--before", nargs="*", metavar="KEY=JSON",
                    help="the 'before' oracle's keywords (default: perturbations=2 antipodal_when_needed=false)")
    ap.add_argument("--after", nargs="*", metavar="KEY=JSON", help="the 'after' oracle's keywords (default: none)")
    ap.add_argument("--json", help="write every figure here")
    args = ap.parse_args()
    protocol = Protocol.load(args.protocol)
    if protocol.split == "test":
        raise SystemExit(f"{args.protocol} is a test protocol: measure on dev protocols only")
    if os.environ.get(_CHILD) != "1":
        raise SystemExit(_rerun_as_trial_process())
    variants = {"before": _kwargs(args.before) if args.before is not None else dict(BEFORE),
                "after": _kwargs(args.after)}
    detectors = {k: load_detector("physics-oracle", **kw) for k, kw in variants.items()}
    specs = trial_list(protocol, load_catalogue(), args.scenes)
    env = make_env(protocol)
    results: dict[str, list[dict]] = {k: [] for k in variants}
    try:
        for n, spec in enumerate(specs):
            order = ("before", "after") if n % 2 == 0 else ("after", "before")
            for name in order:
                results[name].append(run_scene(env, protocol, spec, detectors[name]))
            b, a = results["before"][-1], results["after"][-1]
            print(f"trial {spec.index}: before {b['wall_s']:.1f} s wall / {b['cpu_s']:.1f} s CPU "
                  f"({b['rehearsals']} rehearsals, {b['successes']}/{b['attempts']}), after {a['wall_s']:.1f} s "
                  f"/ {a['cpu_s']:.1f} s ({a['rehearsals']} rehearsals, {a['successes']}/{a['attempts']}); same "
                  f"attempts: {same_attempts(b['rows'], a['rows'])} (pose, outcome and object: "
                  f"{same_attempts(b['rows'], a['rows'], with_score=False)})", flush=True)
    finally:
        env.close()
    unit = "scene" if protocol.kind == "clutter" else "trial"
    summary = {}
    for name, rs in results.items():
        k = len(rs)
        summary[name] = {"kwargs": variants[name], "trials": k,
                         "wall_s_per_trial": sum(r["wall_s"] for r in rs) / k,
                         "cpu_s_per_trial": sum(r["cpu_s"] for r in rs) / k,
                         "detect_s_per_trial": sum(r["detect_s"] for r in rs) / k,
                         "rehearsals_per_attempt": (sum(r["rehearsals"] for r in rs)
                                                    / max(1, sum(r["attempts"] for r in rs))),
                         "rehearsals": sum(r["rehearsals"] for r in rs),
                         "confirmed": sum(r["confirmed"] for r in rs),
                         "attempts": sum(r["attempts"] for r in rs), "successes": sum(r["successes"] for r in rs),
                         "cleared": sum(r["cleared"] for r in rs)}
        s = summary[name]
        print(f"{name} {variants[name]}: {s['wall_s_per_trial']:.1f} s wall, {s['cpu_s_per_trial']:.1f} s CPU per "
              f"{unit} (detector {s['detect_s_per_trial']:.1f} s); {s['rehearsals']} rehearsals "
              f"({s['rehearsals_per_attempt']:.2f} per attempt), {s['confirmed']} confirmed; SR {s['successes']}/"
              f"{s['attempts']}, {s['cleared']}/{k} cleared")
    same = sum(same_attempts(b["rows"], a["rows"]) for b, a in zip(results["before"], results["after"]))
    pose = sum(same_attempts(b["rows"], a["rows"], False) for b, a in zip(results["before"], results["after"]))
    print(f"same attempts in {same}/{len(specs)} {unit}s ({pose}/{len(specs)} ignoring the score column); "
          f"speed-up {summary['before']['cpu_s_per_trial'] / summary['after']['cpu_s_per_trial']:.2f}x CPU, "
          f"{summary['before']['wall_s_per_trial'] / summary['after']['wall_s_per_trial']:.2f}x wall; goal for a "
          f"clutter scene: <= 20 s on one worker")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"protocol": protocol.name, "summary": summary, "same_trials": same,
                       "same_trials_ignoring_score": pose, "trials": results}, f, indent=1)


if __name__ == "__main__":
    main()

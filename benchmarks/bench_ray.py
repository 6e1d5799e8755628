"""The Ray backend's throughput against the number of workers, and its cost per trial over the
local backend: the same isolated trials run with ``--backend local`` and ``--backend ray`` at 1
and 2 workers, back to back in this one benchmark run.

Every run is the command line in a fresh process (``python -m sbgrasp.cli trials isolated ...``),
timed from the launch. Per run: wall time (launch to exit, seconds), start-up (launch to the first
trial's start, ``started_at`` in trials.jsonl: for Ray it includes starting a local Ray, or
joining the cluster), the span of the trials (first trial's start to last trial's end, seconds)
and trials per minute over the wall time and over the span. Overhead per trial of Ray at N
workers = (Ray run's wall - local run's wall) / trials, and the same over the spans (what a
trial costs once both are running: task submission, result transfer, scheduling), in seconds.
Each Ray run's attempts are checked identical to the local run's (outcome, grasp, lifted object,
every other field but the timings).

Without ``--address`` Ray runs locally on 127.0.0.1 with N CPUs (``run_ray`` starts it); with
``--address HOST:PORT`` the Ray runs go to that cluster (its token and ``PYTHONPATH`` from the
environment; docs/guide/cluster.md).

Run: python benchmarks/bench_ray.py [--detector antipodal] [--trials 12] [--workers 1 2] [--address HOST:PORT]
       [--json OUT]
Needs the ray extra (pip install 'sbgrasp[ray]'). Run it on an otherwise idle machine with at least
as many cores as the largest worker count.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from bench_trials import timed_trials  # this folder is on sys.path when a benchmark runs

VOLATILE_ATTEMPT = {"timings_s"}


def cli_run(backend: str, detector: str, workers: int, trials: int, address: str | None = None) -> dict:
    """One ``sbgrasp trials isolated`` run in a fresh process: wall, start-up and trial span (s)."""
    args = ["isolated", "--detector", detector, "--workers", str(workers), "--trials", str(trials),
            "--backend", backend] + (["--address", address] if address else [])
    run = timed_trials(args, prefix="sbgrasp_bench_ray_")
    t0, wall, rows, attempts = run["t0"], run["wall_s"], run["rows"], run["attempts"]
    first = min(r["started_at"] for r in rows)
    last_end = max(r["started_at"] + r["wall_s"] for r in rows)
    span = last_end - first
    return {"backend": backend, "workers": workers, "trials": len(rows),
            "errors": sum(r["status"] != "done" for r in rows), "wall_s": wall, "startup_s": first - t0,
            "span_s": span, "after_last_trial_s": wall - (last_end - t0),
            "trials_per_min_wall": 60.0 * len(rows) / wall, "trials_per_min_span": 60.0 * len(rows) / max(span, 1e-9),
            "attempts": {f"{a['trial']}/{a['attempt']}": {k: v for k, v in a.items() if k not in VOLATILE_ATTEMPT}
                         for a in attempts}}


def _show(r: dict) -> None:
    print(f"{r['backend']:>5}, {r['workers']} worker(s): {r['trials']} trials, wall {r['wall_s']:.1f} s, start-up "
          f"{r['startup_s']:.1f} s, trials {r['span_s']:.1f} s, after the last trial {r['after_last_trial_s']:.1f} s; "
          f"{r['trials_per_min_wall']:.1f} trials/min over the wall, {r['trials_per_min_span']:.1f} over the trials",
          flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--detector", default="antipodal")
    ap.add_argument("--trials", type=int, default=12, help="isolated trials per run")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts (default 1 2)")
    ap.add_argument("--address", help="a Ray cluster's HOST:PORT for the Ray runs (default: a local Ray)")
    ap.add_argument("--json", help="write every figure here")
    args = ap.parse_args()
    import ray

    load = os.getloadavg()[0]
    print(f"load average {load:.2f} at the start (other work on the machine slows every run); "
          f"Ray {ray.__version__}, {os.cpu_count()} cores, {args.trials} isolated trials, detector {args.detector}, "
          f"Ray on {args.address or 'a local Ray (127.0.0.1)'}", flush=True)
    rows = []
    for n in args.workers:  # local and Ray back to back at each worker count: both see the same machine
        local = cli_run("local", args.detector, n, args.trials)
        _show(local)
        on_ray = cli_run("ray", args.detector, n, args.trials, address=args.address)
        _show(on_ray)
        same = on_ray["attempts"] == local["attempts"] and not on_ray["errors"] and not local["errors"]
        rows.append({"workers": n, "local": local, "ray": on_ray, "identical_attempts": same,
                     "overhead_per_trial_wall_s": (on_ray["wall_s"] - local["wall_s"]) / args.trials,
                     "overhead_per_trial_span_s": (on_ray["span_s"] - local["span_s"]) / args.trials})
    print()
    print("| workers | local trials/min | Ray trials/min | Ray start-up (s) "
          "| Ray overhead/trial (s): wall / trials | identical |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['workers']} | {r['local']['trials_per_min_wall']:.1f} ({r['local']['trials_per_min_span']:.1f}) | "
              f"{r['ray']['trials_per_min_wall']:.1f} ({r['ray']['trials_per_min_span']:.1f}) | "
              f"{r['ray']['startup_s']:.1f} | {r['overhead_per_trial_wall_s']:+.2f} / "
              f"{r['overhead_per_trial_span_s']:+.2f} | {'yes' if r['identical_attempts'] else 'NO'} |")
    print("trials/min over the wall time (launch to exit), in brackets over the trials' span (first start to "
          f"last end); load average {load:.2f} at the start, {os.getloadavg()[0]:.2f} at the end")
    if args.json:
        for r in rows:
            for k in ("local", "ray"):
                r[k].pop("attempts", None)
        Path(args.json).write_text(json.dumps({"trials": args.trials, "detector": args.detector,
                                               "address": args.address, "runs": rows}, indent=1))
    if not all(r["identical_attempts"] for r in rows):
        sys.exit(1)


if __name__ == "__main__":
    main()

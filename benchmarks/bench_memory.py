"""Memory and throughput of a long run in one worker: does resident memory grow over 1,000 trials?

Runs ``--trials`` isolated trials of the shipped ``isolated`` protocol's objects (each object in
``--trials / 10`` resting poses and seeds, so no scene repeats) one after another in this process,
as one trial worker does (:func:`sbgrasp.trials.episode.run_trial`, one environment, one
detector), and prints the resident set size (RSS, from ``/proc/self/status``) every ``--every``
trials, the growth from the first sample (taken after ``--warmup`` trials, once first-call costs
are paid) to the last, and the trials per hour.

Run: python benchmarks/bench_memory.py [--trials 1000] [--detector antipodal] [--json OUT]
Goal (issue 32): resident memory growth under 10 % over a 1,000-trial run; trials per hour printed.
Linux only (reads /proc).
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import time
from pathlib import Path


def rss_mib() -> float:
    """Resident set size of this process (MiB), from /proc/self/status (VmRSS)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status (this benchmark needs Linux)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--detector", default="antipodal")
    ap.add_argument("--every", type=int, default=100, help="sample RSS every this many trials")
    ap.add_argument("--warmup", type=int, default=20, help="trials before the first sample")
    ap.add_argument("--json")
    args = ap.parse_args()

    from sbgrasp.catalogue import load_catalogue
    from sbgrasp.detectors.registry import load_detector
    from sbgrasp.trials.episode import make_env, run_trial
    from sbgrasp.trials.protocol import resolve_protocol, trial_list

    base = resolve_protocol("isolated")
    poses = max(1, -(-args.trials // len(base.objects)))
    proto = dataclasses.replace(base, poses_per_object=poses, name="isolated_memory")
    specs = trial_list(proto, load_catalogue(), args.trials)
    env = make_env(proto)
    det = load_detector(args.detector)
    samples = []
    successes = 0
    t0 = time.perf_counter()
    t_first = None
    print(f"{len(specs)} isolated trials, detector {args.detector}, one process")
    for k, spec in enumerate(specs, start=1):
        rows, _ = run_trial(env, det, proto, spec)
        successes += sum(bool(r["success"]) for r in rows)
        if k == args.warmup or (k > args.warmup and (k - args.warmup) % args.every == 0) or k == len(specs):
            gc.collect()
            now = time.perf_counter()
            if t_first is None:
                t_first = now
            samples.append({"trials": k, "rss_mib": rss_mib(), "elapsed_s": now - t0})
            print(f"  after {k:5d} trials: RSS {samples[-1]['rss_mib']:8.1f} MiB, {now - t0:7.1f} s", flush=True)
    env.close()
    wall = time.perf_counter() - t0
    first, last = samples[0], samples[-1]
    growth = (last["rss_mib"] - first["rss_mib"]) / first["rss_mib"]
    timed = last["trials"] - first["trials"]
    per_hour = 3600.0 * timed / max(last["elapsed_s"] - first["elapsed_s"], 1e-9) if timed else None
    print(f"RSS {first['rss_mib']:.1f} MiB after {first['trials']} trials -> {last['rss_mib']:.1f} MiB after "
          f"{last['trials']}: growth {growth:+.1%} (goal under +10 %)")
    print(f"trials per hour (one worker, detector included): {per_hour:.0f}; SR {successes}/{len(specs)}; "
          f"wall {wall:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps({"samples": samples, "growth": growth, "trials_per_hour": per_hour,
                                               "successes": successes, "trials": len(specs), "wall_s": wall,
                                               "detector": args.detector},
                                              indent=1))


if __name__ == "__main__":
    main()

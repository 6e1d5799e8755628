"""Trial throughput as a user sees it: the start-up of a run and where it goes, the speed-up from
1 to 2 workers on a 40-trial run, clutter throughput, and what videos cost.

Every run is the command line in a fresh process (``python -m sbgrasp.cli trials ...``), timed
from the launch. Two measures of start-up:

- the outside one: a 2-trial and a 20-trial run on one worker, back to back; start-up = the
  2-trial run's wall time minus 2 trials at the per-trial time their difference gives (every cost
  a run pays once: interpreter, imports, worker, renderer, detector, first-call costs);
- the inside one: launch to the first trial's start (``started_at`` in trials.jsonl), with its
  parts from the run's config.json (``startup_s``: the first worker's process start, detector load
  and environment build).

Run: python benchmarks/bench_trials.py [--detector antipodal] [--trials 40] [--pairs 1] [--scenes 2] [--json OUT]
Goals (issue 32): outside start-up <= 1.5 s; 2 workers >= 1.8x over 1 on the 40-trial isolated
run (both measured in this one benchmark run); video rendering cheaper than the trial.
Run it on an otherwise idle machine with at least 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed_trials(args: list[str], prefix: str = "sbgrasp_bench_") -> dict:
    """``sbgrasp trials ARGS --out TMP --no-report`` in a fresh process, timed from its launch:
    ``t0`` (launch, epoch s), ``wall_s``, the run's ``config`` and its ``rows`` / ``attempts``.
    Shared with ``bench_ray.py``."""
    out = Path(tempfile.mkdtemp(prefix=prefix)) / "run"
    cmd = [sys.executable, "-m", "sbgrasp.cli", "trials", *args, "--out", str(out), "--no-report"]
    env = {**os.environ, "SBGRASP_PROGRESS": "0"}
    t0 = time.time()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.time() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr.strip().splitlines()[-1:]}")

    def jsonl(name: str) -> list[dict]:
        return [json.loads(line) for line in (out / name).read_text().splitlines() if line.strip()]

    return {"t0": t0, "wall_s": wall, "config": json.loads((out / "config.json").read_text()),
            "rows": jsonl("trials.jsonl"), "attempts": jsonl("attempts.jsonl")}


def cli_run(kind: str, detector: str, workers: int, trials: int | None = None, scenes: int | None = None,
            video: str = "none", extra: list[str] | None = None) -> dict:
    """One ``sbgrasp trials`` run in a fresh process: wall time, start-up and its parts."""
    args = [kind, "--detector", detector, "--workers", str(workers), "--video", video]
    if trials is not None:
        args += ["--trials", str(trials)]
    if scenes is not None:
        args += ["--scenes", str(scenes)]
    run = timed_trials(args + (extra or []))
    t0, wall, cfg, rows, attempts = run["t0"], run["wall_s"], run["config"], run["rows"], run["attempts"]
    first = min(r["started_at"] for r in rows)
    last_end = max(r["started_at"] + r["wall_s"] for r in rows)
    busy = [sum(r["wall_s"] for r in rows if r.get("worker_pid") == pid) for pid in {r.get("worker_pid") for r in rows}]
    return {"kind": kind, "workers": workers, "trials": len(rows), "wall_s": wall,
            "startup_s": first - t0, "startup_parts_s": cfg.get("startup_s", {}),
            "after_last_trial_s": wall - (last_end - t0), "trial_wall_s": sum(r["wall_s"] for r in rows),
            "detect_s": sum(float(a["timings_s"].get("detect", 0.0)) for a in attempts),
            "video_render_s": sum(float(r.get("video_render_s") or 0.0) for r in rows),
            "successes": sum(r["successes"] for r in rows), "attempts": len(attempts),
            "worker_busy_s": sorted(busy)}


def _show(name: str, r: dict) -> None:
    parts = r["startup_parts_s"]
    print(f"{name}: {r['trials']} trials on {r['workers']} worker(s): wall {r['wall_s']:.2f} s, start-up "
          f"{r['startup_s']:.2f} s (worker process {parts.get('process_start')} s, detector {parts.get('detector')} s, "
          f"environment {parts.get('env')} s; pool start to ready {parts.get('pool_start_to_ready')} s), "
          f"after the last trial {r['after_last_trial_s']:.2f} s, trials {r['trial_wall_s']:.2f} s "
          f"(detector {r['detect_s']:.2f} s), busy per worker {[round(b, 2) for b in r['worker_busy_s']]} s, "
          f"SR {r['successes']}/{r['attempts']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--detector", default="antipodal")
    ap.add_argument("--trials", type=int, default=40, help="isolated trials of the 1- vs 2-worker runs (of isolated_120)")
    ap.add_argument("--startup-runs", type=int, nargs=2, default=(2, 20), metavar=("SHORT", "LONG"),
                    help="trials of the two one-worker runs of the outside start-up measure")
    ap.add_argument("--pairs", type=int, default=3, help="1- and 2-worker runs, back to back, this many times (median)")
    ap.add_argument("--startup-repeats", type=int, default=3,
                    help="the outside start-up measure (a short and a long run, back to back) this many times (median)")
    ap.add_argument("--scenes", type=int, default=2, help="clutter scenes (0: skip)")
    ap.add_argument("--video-trials", type=int, default=4, help="isolated trials with videos (0: skip)")
    ap.add_argument("--json")
    args = ap.parse_args()
    out: dict = {}
    start = cli_run("isolated", args.detector, 1, trials=1)
    _show("start-up (1 trial)", start)
    out["startup"] = start
    n_short, n_long = args.startup_runs
    repeats = []
    for _ in range(max(1, args.startup_repeats)):  # back to back, so that both runs of a repeat see the same machine
        short = cli_run("isolated", args.detector, 1, trials=n_short)
        long_ = cli_run("isolated", args.detector, 1, trials=n_long)
        per_trial = (long_["wall_s"] - short["wall_s"]) / (n_long - n_short)
        outside = short["wall_s"] - n_short * per_trial
        repeats.append({"short_wall_s": short["wall_s"], "long_wall_s": long_["wall_s"], "per_trial_s": per_trial,
                        "startup_s": outside})
        print(f"outside start-up: {n_short} trials {short['wall_s']:.2f} s, {n_long} trials {long_['wall_s']:.2f} s: "
              f"{per_trial:.3f} s per trial, start-up {outside:.2f} s")
    mid = sorted(repeats, key=lambda r: r["startup_s"])[len(repeats) // 2]
    outside = mid["startup_s"]
    out["startup_outside"] = {**mid, "trials": [n_short, n_long], "repeats": repeats}
    print(f"outside start-up, median of {len(repeats)}: {outside:.2f} s (goal <= 1.5 s)")
    pairs = []
    for k in range(args.pairs):  # back to back, so that both runs of a pair see the same machine
        # isolated_120: enough trials for --trials 40 (the shipped `isolated` protocol has 30)
        proto = ["--protocol", str(Path(__file__).resolve().parent / "protocols" / "isolated_120.json")]
        one = cli_run("isolated", args.detector, 1, trials=args.trials, extra=proto)
        two = cli_run("isolated", args.detector, 2, trials=args.trials, extra=proto)
        _show(f"isolated, 1 worker (pair {k + 1})", one)
        _show(f"isolated, 2 workers (pair {k + 1})", two)
        pairs.append({"1_worker": one, "2_workers": two, "speedup_1_to_2": one["wall_s"] / two["wall_s"]})
    ratios = sorted(p["speedup_1_to_2"] for p in pairs)
    out["isolated"] = {"pairs": pairs, "speedup_1_to_2": ratios[len(ratios) // 2]}
    print(f"speed-up 1 -> 2 workers on {pairs[0]['1_worker']['trials']} trials: " + ", ".join(f"x{r:.2f}" for r in ratios)
          + f" (median x{out['isolated']['speedup_1_to_2']:.2f}; goal >= 1.8)")
    if args.scenes > 0:
        c1 = cli_run("clutter", args.detector, 1, scenes=args.scenes)
        _show("clutter, 1 worker", c1)
        out["clutter"] = {"1_worker": c1}
    if args.video_trials > 0:
        vid = cli_run("isolated", args.detector, 1, trials=args.video_trials, video="all")
        out["video"] = {"render_s": vid["video_render_s"], "trial_wall_s": vid["trial_wall_s"],
                        "video_share_of_trial": vid["video_render_s"] / max(vid["trial_wall_s"], 1e-9)}
        print(f"video: {vid['video_render_s']:.2f} s rendering in {vid['trial_wall_s']:.2f} s of trials "
              f"({out['video']['video_share_of_trial']:.0%})")
    print(f"start-up before the first trial (inside measure): {start['startup_s']:.2f} s; "
          f"outside measure: {outside:.2f} s (goal <= 1.5 s)")
    print(json.dumps({k: (v if k != "startup" else {"startup_s": v["startup_s"], **v["startup_parts_s"]})
                      for k, v in out.items() if k in ("startup",)}, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

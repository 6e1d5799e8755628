"""Trial throughput: trials per minute per core for both protocols, where the time goes
(physics, rendering, detection, motion), the speed-up from 1 to 2 workers, and what videos cost.

Run: python benchmarks/bench_trials.py [--detector antipodal] [--trials 8] [--scenes 2]
Goal (README): at least 1.8x from 1 to 2 workers on 2 cores; video rendering cheaper than the trial.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from sbgrasp.trials.protocol import resolve_protocol
from sbgrasp.trials.results import load_run
from sbgrasp.trials.runner import RunOptions, run_trials


def _run(proto, detector, workers, video="none", limit=None):
    out = Path(tempfile.mkdtemp()) / "run"
    t0 = time.perf_counter()
    summary = run_trials(proto, detector, RunOptions(out_dir=str(out), workers=workers, limit=limit,
                                                     video=video, progress=False, report=False))
    wall = time.perf_counter() - t0
    run = load_run(out)
    phases: dict[str, float] = {}
    for a in run.attempts:
        for k, v in (a.get("timings_s") or {}).items():
            phases[k] = phases.get(k, 0.0) + float(v)
    total = sum(phases.values()) or 1.0
    video_s = sum(float(t.get("video_render_s") or 0.0) for t in run.trials)
    trial_s = sum(float(t.get("wall_s") or 0.0) for t in run.trials)
    return {"workers": workers, "trials": len(run.trials), "wall_s": wall,
            "trials_per_min": 60 * len(run.trials) / wall, "trials_per_min_per_core": 60 * len(run.trials) / wall / workers,
            "sr": summary["sr"], "scr": summary.get("scr"),
            "phase_share": {k: v / total for k, v in sorted(phases.items(), key=lambda kv: -kv[1])},
            "video_render_s": video_s, "trial_wall_s": trial_s}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--detector", default="antipodal")
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--json")
    args = ap.parse_args()
    iso = resolve_protocol("isolated")
    clu = resolve_protocol("clutter").with_overrides(scenes=args.scenes)
    out = {}
    for name, proto, limit in (("isolated", iso, args.trials), ("clutter", clu, None)):
        one = _run(proto, args.detector, 1, limit=limit)
        two = _run(proto, args.detector, 2, limit=limit)
        out[name] = {"1_worker": one, "2_workers": two, "speedup_1_to_2": one["wall_s"] / two["wall_s"]}
    vid = _run(iso, args.detector, 1, video="all", limit=args.trials)
    out["video"] = {"render_s": vid["video_render_s"], "trial_wall_s": vid["trial_wall_s"],
                    "video_share_of_trial": vid["video_render_s"] / max(vid["trial_wall_s"], 1e-9)}
    print(json.dumps(out, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

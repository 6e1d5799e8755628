"""Per-frame inference time of the shipped learned detectors, split into preprocessing / network / decoding / CD.

    python benchmarks/bench_inference.py [--detectors baseline full full+fs full+obs] [--scenes 3]
                                         [--repeats 3] [--threads 2] [--no-cd] [--json OUT.json]

A detector may carry keywords: ``full+obs?fit_width=false&upright_power=0`` (JSON values).

Renders ``--scenes`` cluttered scenes (gymnasium ``sbgrasp/ClutterGrasp-v0``, seeds 0..), then
measures each detector in its own subprocess (so that its peak memory, the process's
maximum resident set size, is its own): one warm-up call, then ``--repeats`` calls per
scene. Prints the mean seconds per frame of each stage, the total, grasps returned and the
peak RSS. The goal for the ``cpu`` preset is < 0.5 s per frame on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

STAGES = ("preprocess", "network", "decode", "cd")


def parse_spec(spec: str) -> tuple[str, dict]:
    """``NAME`` or ``NAME?key=JSON&key=JSON`` (detector keywords, e.g.
    ``full+obs?upright_power=0``; a value that is not JSON is a string)."""
    name, _, query = spec.partition("?")
    kwargs = {}
    for item in filter(None, query.split("&")):
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"bench_inference: {item!r} in {spec!r} is not key=value")
        try:
            kwargs[key] = json.loads(value)
        except ValueError:
            kwargs[key] = value
    return name, kwargs


def _worker(args) -> int:
    import torch

    torch.set_num_threads(args.threads)
    from sbgrasp.detectors.base import DetectorInput
    from sbgrasp.detectors.registry import load_detector

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    name, kwargs = parse_spec(args.worker)
    det = load_detector(name, **{"collision_detection": not args.no_cd, **kwargs})
    load_s = time.perf_counter() - t
    inps = []
    for f in args.obs:
        z = np.load(f)
        inps.append(DetectorInput.from_observation({k: z[k] for k in z.files},
                                                   workspace_min_m=tuple(z["workspace_min_m"]),
                                                   workspace_max_m=tuple(z["workspace_max_m"])))
    det.detect(inps[0])  # warm-up
    rec = {s: [] for s in STAGES}
    tot, n_grasps = [], []
    for inp in inps:
        for _ in range(args.repeats):
            t = time.perf_counter()
            g = det.detect(inp)
            tot.append(time.perf_counter() - t)
            for s in STAGES:
                rec[s].append(det.inner.last_timing[s])
            n_grasps.append(len(g))
    out = {"detector": args.worker, "threads": args.threads, "cd": not args.no_cd, "frames": len(tot),
           "load_s": load_s, **{s: float(np.mean(v)) for s, v in rec.items()},
           "total": float(np.mean(tot)), "total_max": float(np.max(tot)), "grasps": float(np.mean(n_grasps)),
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
           "rss_before_load_mb": rss0 / 1024.0}
    print("RESULT " + json.dumps(out))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detectors", nargs="+", default=["baseline", "full", "full+fs", "full+obs"])
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-cd", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--obs", nargs="*", default=[], help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args)

    from sbgrasp.training.detect import fresh_observation

    tmp = Path(tempfile.mkdtemp(prefix="bench_inference_"))
    files = []
    for s in range(args.scenes):
        obs, lo, hi = fresh_observation(s, clutter=True)
        f = tmp / f"obs{s}.npz"
        np.savez(f, **obs, workspace_min_m=np.asarray(lo), workspace_max_m=np.asarray(hi))
        files.append(str(f))
    results = []
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
    print(f"{'detector':10s} {'prep':>7s} {'network':>8s} {'decode':>7s} {'cd':>7s} {'total':>7s} {'max':>7s} "
          f"{'grasps':>7s} {'peakMB':>7s}   (s per frame, {args.threads} threads, CD {'off' if args.no_cd else 'on'})")
    for d in args.detectors:
        cmd = [sys.executable, __file__, "--worker", d, "--threads", str(args.threads), "--repeats",
               str(args.repeats), "--obs", *files] + (["--no-cd"] if args.no_cd else [])
        p = subprocess.run(cmd, capture_output=True, text=True, env=env)
        line = next((x for x in p.stdout.splitlines() if x.startswith("RESULT ")), None)
        if p.returncode != 0 or line is None:
            print(f"{d:10s} FAILED: {p.stderr.strip().splitlines()[-1] if p.stderr.strip() else p.returncode}")
            continue
        r = json.loads(line[7:])
        results.append(r)
        print(f"{d:10s} {r['preprocess']:7.3f} {r['network']:8.3f} {r['decode']:7.3f} {r['cd']:7.3f} "
              f"{r['total']:7.3f} {r['total_max']:7.3f} {r['grasps']:7.1f} {r['peak_rss_mb']:7.0f}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

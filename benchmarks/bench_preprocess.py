"""A learned detector's preprocessing, stage by stage: depth to points, the workspace masks with
and without the thin-part step, and the thin-part mask alone (milliseconds per frame).

    python benchmarks/bench_preprocess.py [--scenes 3] [--repeats 20]

Renders ``--scenes`` cluttered scenes (gymnasium ``sbgrasp/ClutterGrasp-v0``, seeds 0..) and times
each stage ``--repeats`` times per scene after one warm-up call, one process, numpy only. Prints
the mean per frame, the workspace's share of the camera's points, and the ratio of the masks with
thin parts to the masks without (the thin-part step's cost, measured in the same run).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _ms(fn, repeats: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=20)
    a = ap.parse_args(argv)
    from sbgrasp.detectors import learned as L
    from sbgrasp.detectors.base import DetectorInput
    from sbgrasp.training.detect import fresh_observation

    rows = []
    for s in range(a.scenes):
        obs, lo, hi = fresh_observation(s, clutter=True)
        inp = DetectorInput.from_observation(obs, workspace_min_m=tuple(lo), workspace_max_m=tuple(hi))
        cam = inp.point_cloud("camera")
        world, _, _, _ = L._workspace_masks(inp, cam, L.FG_HEIGHT_M, L.MARGIN_M, thin_parts=False)
        x, y, z = world.T
        in_ws = (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]) & (z <= hi[2])
        w = world[in_ws]
        rows.append({
            "points": len(cam), "workspace": int(in_ws.sum()),
            "depth_to_points": _ms(lambda: inp.point_cloud("camera"), a.repeats),
            "masks_thin": _ms(lambda: L._workspace_masks(inp, cam, L.FG_HEIGHT_M, L.MARGIN_M, True), a.repeats),
            "masks_plain": _ms(lambda: L._workspace_masks(inp, cam, L.FG_HEIGHT_M, L.MARGIN_M, False), a.repeats),
            "thin_mask": _ms(lambda: L.thin_part_mask(w, float(lo[2]), L.FG_HEIGHT_M), a.repeats),
        })
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    print(f"{a.scenes} clutter scenes, {a.repeats} repeats: {mean['points']:.0f} points, "
          f"{mean['workspace']:.0f} in the workspace box")
    for k in ("depth_to_points", "masks_plain", "masks_thin", "thin_mask"):
        print(f"  {k:16s} {mean[k]:6.1f} ms")
    print(f"  masks with / without thin parts: {mean['masks_thin'] / mean['masks_plain']:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

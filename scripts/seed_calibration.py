#!/usr/bin/env python3
"""How a learned detector's graspable head rates table seeds and object seeds.

Two sources of clouds, each printed per frame (mean graspable probability of the seeds on the
table and on objects, and how many seeds pass the 0.5 threshold):

- ``--obs DIR``: observations saved by ``sbgrasp trials ... --save-observations DIR`` (cell
  clouds, preprocessed as the detector does, with ``--margin`` as its crop margin); a seed is on
  the table when it lies within the table band (4 mm) of the table plane;
- ``--data DIR``: frames of a generated dataset's ``--split`` as training samples
  (``GraspDataset``, no augmentation); a seed is on the table when its label is 0.

A head that is calibrated in training but rates table seeds as graspable in the cell points at
a difference between the two inputs (crop size, point density), not at the weights alone.

    python scripts/seed_calibration.py --detector baseline --obs runs/obs_spoon --margin 0.02
    python scripts/seed_calibration.py --detector baseline --data runs/default --frames 3
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np


def _rate(det, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(graspable probability (S,), seed indices into ``points_cam`` (S,)) of the plain seeds."""
    import torch

    from sbgrasp.nn.sampling import predict_with_sampling

    x = torch.from_numpy(points_cam.astype(np.float32)).unsqueeze(0)
    with torch.no_grad():
        pred = predict_with_sampling(det.model, x, "plain", graspable_only=True, min_seeds=det.min_seeds)
    prob = torch.softmax(pred["graspable_logits"].float(), dim=-1)[0, :, 1].numpy()
    return prob, pred["seed_inds"][0].numpy().astype(np.int64)


def _line(name: str, prob: np.ndarray, on_table: np.ndarray, extra: str = "") -> str:
    def mean(m):
        return f"{prob[m].mean():.2f}" if m.any() else "-"
    return (f"{name}: seeds {len(prob)}, on the table {int(on_table.sum())} (p {mean(on_table)}), "
            f"on objects {int((~on_table).sum())} (p {mean(~on_table)}), pass {int((prob > 0.5).sum())}{extra}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--detector", default="baseline", choices=["baseline", "full"], help="shipped weights")
    ap.add_argument("--weights", default=None, help="other weights (a checkpoint) for the variant")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--obs", type=Path, help="a --save-observations directory")
    src.add_argument("--data", type=Path, help="a generated dataset")
    ap.add_argument("--split", default="train")
    ap.add_argument("--frames", type=int, default=3, help="--data: frames spread over the split")
    ap.add_argument("--margin", type=float, default=0.02, help="--obs: crop margin (m)")
    args = ap.parse_args(argv)

    from sbgrasp.detectors.learned import TABLE_BAND_M, LearnedDetector, preprocess

    det = LearnedDetector(args.detector, weights=args.weights, threads=1)
    if args.obs:
        from sbgrasp.detectors.remote import load_observation

        files = sorted(args.obs.glob("*.npz"))
        if not files:
            print(f"no observations (*.npz) in {args.obs}", file=sys.stderr)
            return 2
        for f in files:
            inp = load_observation(f)
            rng = np.random.default_rng([0, max(0, inp.trial), max(0, inp.attempt)])
            pts, cut = preprocess(inp, det.config.num_points, rng, margin_m=args.margin)
            prob, inds = _rate(det, pts)
            T = np.asarray(inp.T_world_cam, dtype=np.float64)
            z = pts[inds] @ T[2, :3] + T[2, 3]
            print(_line(f.stem, prob, z < float(inp.workspace_min_m[2]) + TABLE_BAND_M, f", crop {len(cut)} points"))
    else:
        from sbgrasp.data.dataset import GraspDataset, SampleConfig, in_box, workspace_box

        sc = replace(SampleConfig(), num_points=det.config.num_points, augment=False, ncm=False)
        ds = GraspDataset(args.data, args.split, sc)
        for i in np.linspace(0, len(ds) - 1, max(1, args.frames)).astype(int):
            s = ds[int(i)]
            frame = ds.ds.load_frame(s["scene_id"], s["frame"])
            pts, lab = frame.cloud(clean=False)
            crop = int(in_box(pts, frame.T_world_cam, workspace_box(pts, lab, frame.T_world_cam,
                                                                    sc.workspace_margin_m)).sum())
            prob, inds = _rate(det, s["point_clouds"])
            print(_line(f"{s['scene_id']} frame {s['frame']}", prob, s["cloud_labels"][inds] == 0,
                        f", crop {crop} points"))
    return 0


if __name__ == "__main__":
    sys.exit(main())

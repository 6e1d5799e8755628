#!/usr/bin/env python3
"""Quality of a segmentation net (the one OBS uses) on a dataset split, and its mean shift's cost.

    python scripts/seg_quality.py WEIGHTS DATA SPLIT [--out OUT.json] [--threads 1]

For every frame of ``DATA``'s ``SPLIT`` (the network input of ``GraspDataset``, no
augmentation on test splits): foreground precision / recall (means over frames), the error of the
centre votes (|point + predicted offset - its instance's centroid| over the object points, metres:
median and 90th percentile, the offset target of ``losses.seg_loss``), and, for several caps of the
mean shift (seeds, votes), the instance recall at IoU >= 0.5 / 0.75 and the mean best IoU over the
ground-truth objects with at least 30 points, with the clustering's milliseconds per frame. Row
``perfect_votes``: the same clustering (default caps) of the ground-truth object points voting
exactly for their centroids, the ceiling that the mean shift's parameters leave.
Prints and writes the figures as JSON.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

CAPS = {"s512_v4096": dict(max_seeds=512, max_votes=4096), "s256_v2048": dict(max_seeds=256, max_votes=2048),
        "s128_v2048": dict(max_seeds=128, max_votes=2048), "s256_v1024": dict(max_seeds=256, max_votes=1024)}
MIN_OBJECT_POINTS = 30


def best_ious(gt: np.ndarray, pred: np.ndarray) -> list[float]:
    """Per ground-truth object (label > 0, at least ``MIN_OBJECT_POINTS`` points) the best IoU of
    a predicted instance (label >= 0) with it."""
    out = []
    for i in np.unique(gt):
        g = gt == i
        if i <= 0 or g.sum() < MIN_OBJECT_POINTS:
            continue
        best = 0.0
        for k in np.unique(pred[g]):
            if k >= 0:
                p = pred == k
                best = max(best, float((g & p).sum() / (g | p).sum()))
        out.append(best)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights")
    ap.add_argument("data")
    ap.add_argument("split")
    ap.add_argument("--out", default=None)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)

    import torch

    torch.set_num_threads(a.threads)
    from sbgrasp.data.dataset import GraspDataset
    from sbgrasp.detectors.learned import _load
    from sbgrasp.nn import segnet

    ds = GraspDataset(a.data, a.split)
    seg, _ = _load(a.weights, "seg")
    cfg = seg.config
    ious = {k: [] for k in CAPS}
    perfect = []
    ms = {k: 0.0 for k in CAPS}
    fg_p, fg_r, errs = [], [], []
    for i in range(len(ds)):
        s = ds[i]
        gt, pts = s["cloud_labels"], s["point_clouds"]
        with torch.no_grad():
            pred = seg(torch.from_numpy(pts).unsqueeze(0))
        fg = (pred["fg_logits"][0].argmax(-1) == 1).numpy()
        off = pred["center_offsets"][0].numpy()
        obj = gt > 0
        fg_p.append((fg & obj).sum() / max(1, fg.sum()))
        fg_r.append((fg & obj).sum() / max(1, obj.sum()))
        centre = np.zeros_like(pts)
        for k in np.unique(gt[obj]):
            m = gt == k
            centre[m] = pts[m].mean(0)
        errs.append(np.linalg.norm(pts[obj] + off[obj] - centre[obj], axis=1))
        lab = segnet.mean_shift_cluster(torch.from_numpy(centre[obj].astype(np.float32)), sigma=cfg.ms_sigma_m,
                                        iters=cfg.ms_iters, merge_radius=cfg.ms_merge_radius_m,
                                        min_points=cfg.ms_min_points).numpy()
        full = np.full(len(gt), -1)
        full[obj] = lab
        perfect += best_ious(gt, full)
        votes = torch.from_numpy((pts + off)[fg].astype(np.float32))
        for name, caps in CAPS.items():
            t = time.perf_counter()
            lab = segnet.mean_shift_cluster(votes, sigma=cfg.ms_sigma_m, iters=cfg.ms_iters,
                                            merge_radius=cfg.ms_merge_radius_m, min_points=cfg.ms_min_points,
                                            **caps).numpy()
            ms[name] += time.perf_counter() - t
            full = np.full(len(gt), -1)
            full[fg] = lab
            ious[name] += best_ious(gt, full)
    e = np.concatenate(errs) if errs else np.zeros(0)
    res = {"weights": a.weights, "data": f"{a.data}:{a.split}", "frames": len(ds),
           "fg_precision": float(np.mean(fg_p)), "fg_recall": float(np.mean(fg_r)),
           "vote_err_median_m": float(np.median(e)), "vote_err_p90_m": float(np.percentile(e, 90)), "clustering": {}}
    for name in CAPS:
        x = np.array(ious[name])
        res["clustering"][name] = {"objects": len(x), "recall50": float((x >= 0.5).mean()),
                                   "recall75": float((x >= 0.75).mean()), "mean_iou": float(x.mean()),
                                   f"ms_per_frame_{a.threads}thread": 1000 * ms[name] / max(1, len(ds))}
    x = np.array(perfect)
    res["perfect_votes"] = {"objects": len(x), "recall50": float((x >= 0.5).mean()),
                            "recall75": float((x >= 0.75).mean()), "mean_iou": float(x.mean())}
    text = json.dumps(res, indent=1)
    print(text)
    if a.out:
        open(a.out, "w").write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

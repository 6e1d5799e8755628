"""Detector network speed probe on CPU: prints times per frame and peak memory; asserts nothing.

    python benchmarks/bench_models.py [--presets cpu paper] [--models baseline full seg obs]
                                      [--repeats 3] [--threads 2]

Each (model, preset, phase) runs in its own subprocess so that the peak resident memory
(``ru_maxrss`` of the child, minus its size after imports and model construction) belongs
to that phase alone. Phases:

- ``infer``: eval-mode forward (no grad) of one frame (plain, and with BatchNorm folded into
  the convolutions by ``fuse_for_inference``; all seeds cropped, i.e. without the
  ``graspable_only`` saving a trained model gets), then the post-processing of a grasp
  model: decoding to N x 17 and model-free collision detection (CD) on the scene cloud;
  for ``seg`` the mean-shift clustering; for ``obs`` the whole Object Balanced Sampling path
  (seg net + clustering + OBS sampling + interpolation + heads) and Foreground Sampling.
- ``train``: train-mode forward + loss + backward of one frame (batch 1) with synthetic
  labels (``dummy_grasp_labels``, 256 grasp points; ``instance`` labels for seg).

The scene is synthetic: a table plane and eight boxes of 2-8 cm in front of the camera
(camera frame, z forward), N points as the preset wants. Weights are untrained, so the
seg net's foreground is random: the clustering time is measured on ideal votes (each
object point voting for its object's centroid, 3 mm noise), and OBS / FS use those labels.
Reported: min and median over ``--repeats`` after one warm-up. Machine load is printed,
as other processes sharing the cores inflate times.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time

import numpy as np


def make_scene(n_points: int, seed: int = 0):
    """(points (N, 3) float32, instance (N,) int64: 0 table, 1..8 boxes)."""
    rng = np.random.default_rng(seed)
    n_tab = n_points * 2 // 5
    table = np.c_[rng.uniform(-0.25, 0.25, n_tab), rng.uniform(-0.2, 0.2, n_tab), np.full(n_tab, 0.65)]
    sizes = [0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.025]
    centres = rng.uniform([-0.18, -0.14], [0.18, 0.14], size=(8, 2))
    n_obj = n_points - n_tab
    share = np.array(sizes) ** 2
    counts = np.floor(share / share.sum() * n_obj).astype(int)
    counts[-1] += n_obj - counts.sum()
    pts, inst = [table], [np.zeros(n_tab, dtype=np.int64)]
    for k, (s, c, n) in enumerate(zip(sizes, centres, counts)):
        # visible faces: top (towards the camera) and one side
        top = np.c_[rng.uniform(-s / 2, s / 2, n), rng.uniform(-s / 2, s / 2, n), np.full(n, -s)]
        side = top.copy()
        side[: n // 3, 0] = -s / 2
        side[: n // 3, 2] = rng.uniform(-s, 0, n // 3)
        p = side + [c[0], c[1], 0.65]
        pts.append(p)
        inst.append(np.full(n, k + 1, dtype=np.int64))
    pts = np.concatenate(pts).astype(np.float32)
    inst = np.concatenate(inst)
    perm = rng.permutation(len(pts))
    return pts[perm], inst[perm]


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _timed(fn, repeats: int):
    """(min wall, median wall, min process CPU time) in seconds, after one warm-up call."""
    fn()  # warm-up
    ts, cs = [], []
    for _ in range(repeats):
        c = time.process_time()
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    return min(ts), statistics.median(ts), min(cs)


def run_one(model: str, preset: str, phase: str, repeats: int, threads: int) -> dict:
    import torch

    torch.set_num_threads(threads)
    from sbgrasp.nn.collision import ModelFreeCollisionDetector
    from sbgrasp.nn.decode import decode_predictions
    from sbgrasp.nn.losses import dummy_grasp_labels, grasp_loss, seg_loss, sbl_weights_from_counts
    from sbgrasp.nn.models import build_model, count_parameters, fuse_for_inference, make_config
    from sbgrasp.nn.sampling import predict_with_sampling
    from sbgrasp.nn.segnet import mean_shift_cluster

    torch.manual_seed(0)
    variant = "full" if model == "obs" else model
    cfg = make_config(variant, preset)
    net = build_model(cfg)
    pts_np, inst_np = make_scene(cfg.num_points)
    pts = torch.from_numpy(pts_np)[None]
    inst = torch.from_numpy(inst_np)[None]
    res = {"model": model, "preset": preset, "phase": phase, "params": count_parameters(net),
           "num_points": cfg.num_points, "num_seeds": cfg.num_seeds}
    if model == "obs":
        seg = build_model(make_config("seg", preset)).eval()
        res["params"] += count_parameters(seg)
    base_rss = _rss_mb()

    if phase == "train":
        net.train()
        if variant == "seg":
            labels = {"instance": inst}

            def step():
                out = net(pts)
                loss, _ = seg_loss(out, labels, pts)
                loss.backward()
        else:
            labels = dummy_grasp_labels(pts, 256)
            labels["objectness"] = (inst > 0).long()
            w = sbl_weights_from_counts(np.arange(1, 33)) if cfg.sbl else None

            def step():
                out = net(pts, labels["grasp_points"], labels["grasp_points_valid"])
                loss, _ = grasp_loss(out, labels, sbl_weights=w)
                loss.backward()

        res["train_fb_s"] = _timed(step, repeats)
    else:
        net.eval()
        with torch.no_grad():
            res["forward_s"] = _timed(lambda: net(pts), repeats)
            fused = fuse_for_inference(net)
            res["fused_forward_s"] = _timed(lambda: fused(pts), repeats)
            # ideal votes -> clusters (the seg net is untrained)
            fgm = inst[0] > 0
            cent = torch.zeros(9, 3).index_add_(0, inst[0], pts[0]) / torch.bincount(inst[0], minlength=9)[:, None]
            g = torch.Generator().manual_seed(1)
            votes = cent[inst[0][fgm]] + 0.003 * torch.randn(int(fgm.sum()), 3, generator=g)
            labels = torch.full_like(inst[0], -1)

            def cluster():
                labels[fgm] = mean_shift_cluster(votes, cfg.ms_sigma_m, cfg.ms_iters, cfg.ms_merge_radius_m,
                                                 cfg.ms_min_points, cfg.ms_max_seeds)

            if variant == "seg" or model == "obs":
                res["cluster_s"] = _timed(cluster, repeats)
                res["clusters_found"] = int(labels.max()) + 1
            if variant != "seg":
                out = net(pts)
                res["decode_s"] = _timed(lambda: decode_predictions(out, graspable_only=False), repeats)
                grasps = decode_predictions(out, graspable_only=False)[0]
                res["cd_grasps"] = len(grasps)
                res["cd_s"] = _timed(lambda: ModelFreeCollisionDetector(pts_np).detect(grasps), repeats)
            if model == "obs":
                res["seg_forward_s"] = _timed(lambda: seg(pts), repeats)
                seg_fused = fuse_for_inference(seg)
                res["obs_heads_s"] = _timed(lambda: predict_with_sampling(net, pts, "obs", seg_labels=[labels]),
                                            repeats)
                res["fs_heads_s"] = _timed(lambda: predict_with_sampling(net, pts, "fs", seg_labels=[labels]),
                                           repeats)

                def obs_total():
                    sp = seg_fused(pts)  # seg forward (its own clustering replaced by the ideal votes)
                    cluster()
                    o = predict_with_sampling(fused, pts, "obs", seg_labels=[labels])
                    gr = decode_predictions(o)[0]
                    ModelFreeCollisionDetector(pts_np).detect(gr)
                    return sp

                res["obs_total_s"] = _timed(obs_total, repeats)
    res["peak_rss_mb"] = _rss_mb()
    res["peak_delta_mb"] = res["peak_rss_mb"] - base_rss
    return res


def _fmt(t) -> str:
    return f"{t[0]:.3f}/{t[1]:.3f} (cpu {t[2]:.3f})" if isinstance(t, (list, tuple)) else f"{t}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", nargs="+", default=["cpu", "paper"])
    ap.add_argument("--models", nargs="+", default=["baseline", "full", "seg", "obs"])
    ap.add_argument("--phases", nargs="+", default=["infer", "train"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--one", nargs=3, metavar=("MODEL", "PRESET", "PHASE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(run_one(*args.one, repeats=args.repeats, threads=args.threads)))
        return
    import torch

    print(f"# bench_models: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"torch {torch.__version__}, {args.threads} threads, repeats {args.repeats}")
    print(f"# load average at start: {os.getloadavg()}")
    print("# times are seconds per frame: 'min/median wall (cpu = min process CPU seconds, all threads)'; "
          "memory = peak RSS of the phase's process (MB) above its size after model construction")
    for preset in args.presets:
        for model in args.models:
            if model == "obs" and "infer" not in args.phases:
                continue
            for phase in args.phases:
                if model == "obs" and phase == "train":
                    continue
                reps = args.repeats if preset != "paper" else max(1, min(args.repeats, 2))
                cmd = [sys.executable, __file__, "--one", model, preset, phase, "--repeats", str(reps),
                       "--threads", str(args.threads)]
                proc = subprocess.run(cmd, capture_output=True, text=True)
                if proc.returncode != 0:
                    print(f"{preset:5s} {model:8s} {phase:5s} FAILED\n{proc.stderr[-2000:]}")
                    continue
                r = json.loads(proc.stdout.strip().splitlines()[-1])
                parts = [f"{preset:5s} {model:8s} {phase:5s} params {r['params']:>9,d}"]
                for key in ("forward_s", "fused_forward_s", "train_fb_s", "decode_s", "cd_s", "seg_forward_s", "cluster_s",
                            "obs_heads_s", "fs_heads_s", "obs_total_s"):
                    if key in r:
                        parts.append(f"{key[:-2]} {_fmt(r[key])}")
                if "cd_grasps" in r:
                    parts.append(f"({r['cd_grasps']} grasps to CD)")
                if "clusters_found" in r:
                    parts.append(f"(K={r['clusters_found']})")
                parts.append(f"mem +{r['peak_delta_mb']:.0f} MB (peak {r['peak_rss_mb']:.0f})")
                print("  ".join(parts), flush=True)
    print(f"# load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()

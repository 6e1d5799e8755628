"""Overfit check: can a grasp model learn a handful of fixed training frames?

A model that cannot fit a few frames it sees again and again has a defect (labels, targets,
frames, loss), not a schedule problem. :func:`overfit` trains on ``frames`` fixed samples
(no augmentation, the same points every iteration) and reports, in eval mode on those
frames, how often the decoded choice is a labelled grasp:

- ``graspable_acc``: graspable classification accuracy over all seeds;
- ``view_hit``: positive seeds whose predicted top view has a valid grasp (any angle, depth);
- ``angle_hit``: positive (seed, depth) pairs whose predicted angle class is valid there;
- ``grid_hit``: positive seeds whose best predicted (depth, angle) cell is valid (what
  :mod:`sbgrasp.nn.decode` emits with ``read="grid"``).

Run: ``python -m sbgrasp.training.overfit DATA --model baseline --frames 2 --iters 300``.
``--model seg``: the segmentation net on the same frames (:func:`overfit_seg`: foreground
accuracy and the median error of the centre votes, before and after).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


@torch.no_grad()
def hit_rates(model, pts: torch.Tensor, labels: dict, thresh: float = 0.1) -> dict:
    """The check's figures (module doc) of ``model`` in eval mode on one batch."""
    from sbgrasp.nn.losses import grasp_loss

    was = model.training
    model.eval()
    pred = model(pts, labels["grasp_points"], labels["grasp_points_valid"])
    cfg = model.config
    _, terms = grasp_loss(pred, labels, score_loss=cfg.score_loss, angle_loss=cfg.angle_loss)
    B, M = pred["seed_inds"].shape
    gi, tv = pred["seed_grasp_inds"], pred["top_view_inds"]
    bidx = torch.arange(B).unsqueeze(1).expand(B, M)
    obj = torch.gather(labels["objectness"].long(), 1, pred["seed_inds"]) > 0
    vs = labels["view_scores"] if "view_scores" in labels else labels["grasp_scores"].amax(dim=(-2, -1))
    v_seed = vs[bidx, gi].float()  # (B, M, V): best score of each view
    pos_seed = obj & (v_seed.amax(-1) > thresh) & pred["seed_grasp_valid"]
    view_ok = torch.gather(v_seed, -1, tv.unsqueeze(-1)).squeeze(-1) > thresh
    model.train(was)
    return {"graspable_acc": float(terms["graspable_acc"]), "view_hit": float(view_ok[pos_seed].float().mean()),
            "angle_hit": float(terms["angle_hit"]), "grid_hit": float(terms["grid_hit"]),
            "angle_ce": float(terms["angle"]), "loss": float(terms["loss"])}


def _fit(net, step, iters: int, lr: float, log_every: int) -> list[dict]:
    """``iters`` training steps of ``net`` on ``step()`` -> ``(loss, terms)`` (Adam + OneCycle to
    ``lr``, as the trainer); the logged terms every ``log_every`` steps and at the end."""
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(1, iters))
    curve = []
    net.train()
    for i in range(iters):
        loss, terms = step()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if (i + 1) % log_every == 0 or i + 1 == iters:
            rec = {"iter": i + 1, **{k: round(float(v), 4) for k, v in terms.items()}}
            curve.append(rec)
            print(json.dumps(rec), flush=True)
    return curve


@torch.no_grad()
def recalibrate_batchnorm(model, pts: torch.Tensor, labels: dict | None, passes: int = 2) -> None:
    """Recompute every BatchNorm's running statistics for the current weights (cumulative mean
    over ``passes`` training-mode forwards of the batch), so eval mode sees the statistics of the
    model being evaluated rather than of the weights of the last few steps. ``labels`` None: a
    model that takes the points alone (the seg net)."""
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    saved = [m.momentum for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None
    was = model.training
    model.train()
    for _ in range(passes):
        if labels is None:
            model(pts)
        else:
            model(pts, labels["grasp_points"], labels["grasp_points_valid"])
    for m, mo in zip(bns, saved):
        m.momentum = mo
    model.train(was)


def overfit(data: str, model: str = "baseline", preset: str = "cpu", frames: int = 2, iters: int = 300,
            lr: float = 3e-3, seed: int = 0, log_every: int = 50, **overrides) -> dict:
    """Train ``model`` on the first ``frames`` training frames of ``data`` for ``iters`` steps
    (one batch of all frames per step, Adam + OneCycle to ``lr``) and return the figures
    before and after (module doc)."""
    from sbgrasp.data.dataset import GraspDataset, SampleConfig, collate_fn
    from sbgrasp.nn.losses import grasp_loss
    from sbgrasp.nn.models import build_model, make_config
    from sbgrasp.training.trainer import _sbl_weights, batch_to_labels

    torch.manual_seed(seed)
    cfg = make_config(model, preset, **overrides)
    ds = GraspDataset(data, "train", SampleConfig(num_points=cfg.num_points, ncm=False, augment=False, seed=seed,
                                                       compact_labels=True))
    ds.items = ds.items[:frames]
    pts, labels = batch_to_labels(collate_fn([ds[i] for i in range(len(ds))]))
    net = build_model(cfg)
    sbl = _sbl_weights(data) if (cfg.variant == "full" and cfg.sbl) else None
    before = hit_rates(net, pts, labels)
    t0 = time.time()

    def step():
        pred = net(pts, labels["grasp_points"], labels["grasp_points_valid"])
        return grasp_loss(pred, labels, sbl_weights=sbl, alpha=cfg.loss_alpha,
                          score_loss=cfg.score_loss, angle_loss=cfg.angle_loss)

    curve = _fit(net, step, iters, lr, log_every)
    recalibrate_batchnorm(net, pts, labels)
    after = hit_rates(net, pts, labels)
    return {"model": model, "preset": preset, "frames": frames, "iters": iters, "lr": lr,
            "overrides": overrides, "before": before, "after": after, "curve": curve,
            "wall_s": time.time() - t0}


@torch.no_grad()
def seg_figures(model, pts: torch.Tensor, instance: torch.Tensor) -> dict:
    """The seg net's figures in eval mode on one batch: ``fg_acc`` (foreground accuracy over all
    points) and ``vote_err_median_m`` (median over object points of |point + predicted offset -
    its instance's centroid|, metres: the offset target of ``losses.seg_loss``)."""
    was = model.training
    model.eval()
    pred = model(pts)
    model.train(was)
    fg = instance > 0
    acc = float(((pred["fg_logits"].argmax(-1) == 1) == fg).float().mean())
    errs = []
    for b in range(pts.shape[0]):
        x, inst = pts[b], instance[b]
        centre = torch.zeros_like(x)
        for k in torch.unique(inst[inst > 0]):
            m = inst == k
            centre[m] = x[m].mean(0)
        g = inst > 0
        errs.append((x[g] + pred["center_offsets"][b][g] - centre[g]).norm(dim=-1))
    err = torch.cat(errs)
    return {"fg_acc": acc, "vote_err_median_m": float(err.median()) if err.numel() else float("nan")}


def overfit_seg(data: str, preset: str = "cpu", frames: int = 2, iters: int = 300, lr: float = 3e-3,
                seed: int = 0, log_every: int = 50) -> dict:
    """:func:`overfit` for the segmentation net: foreground and centre offsets on ``frames`` fixed
    frames; figures (:func:`seg_figures`) before and after."""
    from sbgrasp.data.dataset import GraspDataset, SampleConfig
    from sbgrasp.nn.losses import seg_loss
    from sbgrasp.nn.models import build_model, make_config

    torch.manual_seed(seed)
    cfg = make_config("seg", preset)
    ds = GraspDataset(data, "train", SampleConfig(num_points=cfg.num_points, ncm=False, augment=False, seed=seed))
    ds.items = ds.items[:frames]
    samples = [ds[i] for i in range(len(ds))]
    pts = torch.from_numpy(np.stack([s["point_clouds"] for s in samples]))
    inst = torch.from_numpy(np.stack([s["cloud_labels"] for s in samples])).long()
    net = build_model(cfg)
    before = seg_figures(net, pts, inst)
    t0 = time.time()
    curve = _fit(net, lambda: seg_loss(net(pts), {"instance": inst}, pts), iters, lr, log_every)
    recalibrate_batchnorm(net, pts, None)
    after = seg_figures(net, pts, inst)
    return {"model": "seg", "preset": preset, "frames": frames, "iters": iters, "lr": lr,
            "before": before, "after": after, "curve": curve, "wall_s": time.time() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--model", default="baseline", choices=("baseline", "full", "seg"))
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--iters", type=int, default=300)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--log-every", type=int, default=50)
    ap.add_argument("--score-loss", default=None, choices=("dense", "masked"))
    ap.add_argument("--angle-loss", default=None, choices=("set", "argmax"))
    ap.add_argument("--out", default=None, help="write the result JSON here")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    ov = {k: v for k, v in (("score_loss", a.score_loss), ("angle_loss", a.angle_loss)) if v}
    if a.model == "seg":
        res = overfit_seg(a.data, a.preset, a.frames, a.iters, a.lr, log_every=a.log_every)
    else:
        res = overfit(a.data, a.model, a.preset, a.frames, a.iters, a.lr, log_every=a.log_every, **ov)
    print(json.dumps({k: res[k] for k in ("before", "after", "wall_s")}, indent=1))
    if a.out:
        from pathlib import Path

        Path(a.out).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

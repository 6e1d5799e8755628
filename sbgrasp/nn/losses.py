"""Labels -> losses: GraspNet-baseline loss with the robust graspable label and SBL weights.

Label interface (the dataset's collate function must produce these names, shapes, units;
B = frames, N = input points, P = labelled grasp points per frame, V = 300 views,
A = 12 in-plane angles, D = 4 depth bins):

==========================  ==================  ===============================================
key                         shape / dtype       meaning
==========================  ==================  ===============================================
``objectness``              (B, N) int/bool     1 where the input point lies on an object
                                                (not the table / background)
``grasp_points``            (B, P, 3) float     labelled grasp points, camera frame, metres
``grasp_points_valid``      (B, P) bool         optional; False marks padding rows (frames
                                                with fewer grasp points); default all True
``grasp_scores``            (B, P, V, A, D)     score label ln(u_max / mu_min) of the grasp
                            float (f16 ok)      with approach ``-generate_views()[v]`` (camera
                                                frame), in-plane angle ``a * pi / 12`` (the
                                                ``rotation_from_approach`` convention), depth
                                                ``DEPTH_BINS_M[d]``; 0 = no passing mu, or
                                                width > 0.1 m, or collision
``grasp_widths``            (B, P, V, A, D)     jaw width of that grasp, metres
``grasp_tolerance``         (B, P, V, A, D)     grasp tolerance, metres (0 .. 0.05)
``view_scores``             (B, P, V) float     optional; defaults to ``grasp_scores`` max over
                                                (A, D), which is the method.md view label
``grasp_score_codes`` +      (B, P, V, A, D)     the compact form instead of ``grasp_scores``:
``score_lut``                 uint8 + (256,)      score = ``score_lut[code]``; then also
                                                ``view_scores`` and ``best_widths`` /
                                                ``best_positive`` (B, P) (width of each point's
                                                best grasp; False = none), see
                                                ``sbgrasp.training.trainer.batch_to_labels``
==========================  ==================  ===============================================

Seeds take the labels of their nearest valid grasp point (the model does the matching when
called with ``grasp_points``, see ``GraspNetModel.forward``). The segmentation net takes
``instance (B, N)`` int64 (0 = table / background, k > 0 = object instance k).

SBL: ``sbl_bin_edges()`` gives T = 32 bins from 0.003 to 0.100 m; ``sbl_histogram`` counts
best-grasp widths; ``sbl_weights_from_counts`` gives ``W_i = 1 - ln(C_i / C_max)``. The
trainer passes the weights (T,) to ``grasp_loss``; ``None`` (the baseline) means no W.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from sbgrasp.grasp import MAX_WIDTH_M

MAX_TOLERANCE_M = 0.05
SBL_BINS = 32
SBL_MIN_WIDTH_M = 0.003
SBL_MAX_WIDTH_M = 0.100

LABEL_KEYS = ("objectness", "grasp_points", "grasp_widths", "grasp_tolerance")


# ----------------------------------------------------------------------------- SBL


def sbl_bin_edges(bins: int = SBL_BINS, lo: float = SBL_MIN_WIDTH_M, hi: float = SBL_MAX_WIDTH_M) -> np.ndarray:
    """The T + 1 bin edges (metres), evenly spaced from ``lo`` to ``hi``."""
    return np.linspace(lo, hi, bins + 1)


def sbl_bin_index(widths, bins: int = SBL_BINS, lo: float = SBL_MIN_WIDTH_M, hi: float = SBL_MAX_WIDTH_M):
    """Bin of each width (numpy or torch, same type back); widths outside [lo, hi] go to the end bins."""
    if isinstance(widths, torch.Tensor):
        i = torch.floor((widths.double() - lo) / (hi - lo) * bins).long()
        return i.clamp(0, bins - 1)
    w = np.asarray(widths, dtype=np.float64)
    return np.clip(np.floor((w - lo) / (hi - lo) * bins).astype(np.int64), 0, bins - 1)


def sbl_histogram(best_widths, bins: int = SBL_BINS) -> np.ndarray:
    """Counts C_i (T,) of best-grasp widths (metres; one per training sample with a valid grasp)."""
    idx = sbl_bin_index(np.asarray(best_widths, dtype=np.float64).reshape(-1), bins)
    return np.bincount(idx, minlength=bins).astype(np.int64)


def sbl_weights_from_counts(counts) -> np.ndarray:
    """``W_i = 1 - ln(C_i / C_max)`` (float64, (T,)); the fullest bin gets 1.

    Empty bins get the largest weight of the non-empty ones (no training sample lands there,
    so the value only matters for samples outside the counted set). All-empty -> all 1.
    """
    c = np.asarray(counts, dtype=np.float64).reshape(-1)
    if c.size == 0 or (c < 0).any():
        raise ValueError("SBL counts must be a non-empty array of non-negative numbers")
    w = np.ones_like(c)
    nz = c > 0
    if not nz.any():
        return w
    w[nz] = 1.0 - np.log(c[nz] / c.max())
    w[~nz] = w[nz].max()
    return w


def best_grasp_widths(scores: torch.Tensor, widths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Width of the highest-score grasp over the trailing (V, A, D) axes: ``width (...)``, ``positive (...)``.

    ``positive`` is False where no grasp has a score > 0 (a negative sample).
    """
    lead = scores.shape[:-3]
    s = scores.reshape(*lead, -1)
    best, arg = s.max(dim=-1)
    w = torch.gather(widths.reshape(*lead, -1), -1, arg.unsqueeze(-1)).squeeze(-1)
    return w, best > 0


def sbl_weight_lookup(widths: torch.Tensor, positive: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """Per-sample SBL weight: ``weights[bin(width)]`` where ``positive``, else 1; all 1 when ``weights`` is None."""
    if weights is None:
        return torch.ones_like(widths, dtype=torch.float32)
    wt = torch.as_tensor(weights, dtype=torch.float32, device=widths.device)
    w = wt[sbl_bin_index(widths, bins=wt.numel())]
    return torch.where(positive, w, torch.ones_like(w))


# ----------------------------------------------------------------------------- grasp loss


def _check_labels(labels: dict) -> None:
    missing = [k for k in LABEL_KEYS if k not in labels]
    if "grasp_scores" not in labels and not {"grasp_score_codes", "score_lut"} <= set(labels):
        missing.append("grasp_scores (or grasp_score_codes + score_lut)")
    if missing:
        raise KeyError(f"labels lack {missing}; expected {LABEL_KEYS} and grasp_scores (see sbgrasp.nn.losses)")


def _score_gather(labels: dict, dev):
    """``fn(index tuple) -> float32 scores`` over the (B, P, V, A, D) score labels, float or compact."""
    if "grasp_score_codes" in labels:
        codes = labels["grasp_score_codes"].to(dev)
        lut = labels["score_lut"].to(dev).float()
        return lambda *idx: lut[codes[idx].long()]
    s = labels["grasp_scores"].to(dev)
    return lambda *idx: s[idx].float()


def grasp_loss(
    pred: dict,
    labels: dict,
    *,
    sbl_weights=None,
    alpha: float = 0.2,
    graspable_min_views: int = 10,
    graspable_score_thresh: float = 0.1,
    operation_score_thresh: float = 0.1,
    score_loss: str = "dense",
    angle_loss: str = "set",
    angle_set_ratio: float = 0.8,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Total loss and its terms for a ``GraspNetModel`` training forward (called with grasp_points).

    ``L = CE_graspable + MSE_view + alpha * (Huber_score + CE_angle + Huber(dw / 0.1) + Huber(dtol / 0.05))``

    - graspable target (per seed): on an object and more than ``graspable_min_views`` of its
      views have a best (angle x depth) score > ``graspable_score_thresh``; CE unweighted,
      mean over all seeds.
    - view: MSE over the V view scores of seeds on objects, weighted per seed by SBL
      (width of the seed's best grasp over V x A x D); normalised by the weighted seed count.
    - operation, at the predicted top view. A *positive* (seed, depth) is on an object with a
      target score (best over A) > ``operation_score_thresh``; a positive seed has one at
      some depth.

      * score (``score_loss="dense"``, default): Huber over every (depth, angle) of every
        positive seed, zeros included, so the score grid learns to rank bad depths and
        angles low and decoding can read (angle, depth) from it (``"masked"``: only the
        target angle of positive (seed, depth) pairs, graspnet-baseline's original loss).
      * angle (``angle_loss="set"``, default): many angles are often equally good (a
        sphere, the two sides of a box), so the target is the *set* of angles whose score
        is at least ``angle_set_ratio`` x the best, and the loss is ``-log sum_{a in set} p(a)``
        (any of them is right); ``"argmax"``: single-label cross-entropy at the first argmax.
      * width and tolerance: Huber at the target (argmax) angle of positive (seed, depth).

      Each term is weighted by SBL (per (seed, depth), the width at the target) and divided
      by the sum of its weights (the reference's normalisation: SBL moves weight between
      samples, it does not scale the loss).

    ``sbl_weights`` (T,) from ``sbl_weights_from_counts``, or None for no weighting
    (the baseline). Returns ``(total, terms)``; ``terms`` are detached scalars plus counts.
    """
    if score_loss not in ("dense", "masked"):
        raise ValueError(f"score_loss must be 'dense' or 'masked', got {score_loss!r}")
    if angle_loss not in ("set", "argmax"):
        raise ValueError(f"angle_loss must be 'set' or 'argmax', got {angle_loss!r}")
    _check_labels(labels)
    if "seed_grasp_inds" not in pred:
        raise KeyError("grasp_loss needs a training forward: call the model with grasp_points "
                       "(and grasp_points_valid) so that seeds are matched to labelled grasp points")
    seed_inds = pred["seed_inds"]
    B, M = seed_inds.shape
    dev = seed_inds.device
    obj = torch.gather(labels["objectness"].to(dev).long(), 1, seed_inds) > 0  # (B, M)
    gi = pred["seed_grasp_inds"]
    gvalid = pred.get("seed_grasp_valid", torch.ones_like(gi, dtype=torch.bool))
    scores_at = _score_gather(labels, dev)
    widths_p = labels["grasp_widths"].to(dev)
    tol_p = labels["grasp_tolerance"].to(dev)
    bidx = torch.arange(B, device=dev).unsqueeze(1).expand(B, M)

    # per grasp point: view labels and best width, then gathered to the seeds
    if "view_scores" in labels:
        view_p = labels["view_scores"].to(dev).float()
    else:
        view_p = labels["grasp_scores"].to(dev).amax(dim=(-2, -1)).float()  # (B, P, V)
    view_label = view_p[bidx, gi] * gvalid.unsqueeze(-1)  # (B, M, V)
    n_good_views = (view_label > graspable_score_thresh).sum(-1)
    graspable = obj & (n_good_views > graspable_min_views)

    l_graspable = F.cross_entropy(pred["graspable_logits"].reshape(B * M, 2).float(), graspable.reshape(-1).long())

    if sbl_weights is not None:
        if "best_widths" in labels:
            bw_p, pos_p = labels["best_widths"].to(dev).float(), labels["best_positive"].to(dev)
        else:
            bw_p, pos_p = best_grasp_widths(labels["grasp_scores"].to(dev).float(), widths_p.float())  # (B, P)
        w_seed = sbl_weight_lookup(bw_p[bidx, gi], pos_p[bidx, gi] & gvalid, sbl_weights)
    else:
        w_seed = torch.ones(B, M, device=dev)
    vw = obj.float() * w_seed
    mse = (pred["view_scores"].float() - view_label) ** 2
    l_view = (mse.mean(-1) * vw).sum() / (vw.sum() + 1e-6)

    # operation labels at the predicted top view
    tv = pred["top_view_inds"]
    s_tv = scores_at(bidx, gi, tv) * gvalid[..., None, None]  # (B, M, A, D)
    w_tv = widths_p[bidx, gi, tv].float()
    t_tv = tol_p[bidx, gi, tv].float()
    s_tv, w_tv, t_tv = (x.transpose(-1, -2) for x in (s_tv, w_tv, t_tv))  # (B, M, D, A)
    target_score, target_angle = s_tv.max(dim=-1)  # (B, M, D)
    ta = target_angle.unsqueeze(-1)
    target_width = torch.gather(w_tv, -1, ta).squeeze(-1)
    target_tol = torch.gather(t_tv, -1, ta).squeeze(-1)
    omask = (obj.unsqueeze(-1) & (target_score > operation_score_thresh)).float()  # (B, M, D)
    w_op = sbl_weight_lookup(target_width, target_score > 0, sbl_weights) if sbl_weights is not None \
        else torch.ones_like(target_width)
    wm = omask * w_op
    n_op = wm.sum() + 1e-6

    p_width = torch.gather(pred["grasp_width"].float(), -1, ta).squeeze(-1)
    p_tol = torch.gather(pred["grasp_tolerance"].float(), -1, ta).squeeze(-1)
    logits = pred["grasp_angle_logits"].float()
    A = logits.shape[-1]
    if score_loss == "dense":
        seed_pos = omask.amax(dim=-1, keepdim=True)  # (B, M, 1): every depth of a positive seed
        # SBL weight of the seed: the weight of its best depth's target
        w_seed_op = (w_op * omask).amax(dim=-1, keepdim=True) if sbl_weights is not None \
            else torch.ones_like(seed_pos)
        ws = (seed_pos * w_seed_op).expand_as(target_score).unsqueeze(-1)  # (B, M, D, 1)
        hub = F.huber_loss(pred["grasp_score"].float(), s_tv, reduction="none", delta=1.0)  # (B, M, D, A)
        l_score = (hub * ws).sum() / (ws.sum() * A + 1e-6)
    else:
        p_score = torch.gather(pred["grasp_score"].float(), -1, ta).squeeze(-1)
        l_score = (F.huber_loss(p_score, target_score, reduction="none", delta=1.0) * wm).sum() / n_op
    if angle_loss == "set":
        in_set = (s_tv >= angle_set_ratio * target_score.unsqueeze(-1)) & (s_tv > 0)
        in_set = in_set | F.one_hot(target_angle, A).bool()
        logp = F.log_softmax(logits, dim=-1)
        ce = -torch.logsumexp(logp.masked_fill(~in_set, float("-inf")), dim=-1)
    else:
        ce = F.cross_entropy(logits.reshape(-1, A), target_angle.reshape(-1), reduction="none").view_as(wm)
    l_angle = (ce * wm).sum() / n_op
    l_width = (F.huber_loss(p_width / MAX_WIDTH_M, target_width / MAX_WIDTH_M, reduction="none", delta=1.0)
               * wm).sum() / n_op
    l_tol = (F.huber_loss(p_tol / MAX_TOLERANCE_M, target_tol / MAX_TOLERANCE_M, reduction="none", delta=1.0)
             * wm).sum() / n_op

    total = l_graspable + l_view + alpha * (l_score + l_angle + l_width + l_tol)
    with torch.no_grad():
        gl = pred["graspable_logits"].argmax(-1)
        pos = omask > 0
        pa = logits.argmax(-1)
        hit_angle = torch.gather(s_tv, -1, pa.unsqueeze(-1)).squeeze(-1) > operation_score_thresh
        # the grasp decoding would pick from the score grid: (depth, angle) of the best predicted score
        ps = pred["grasp_score"].float().reshape(B, M, -1).argmax(-1)
        grid_hit = torch.gather(s_tv.reshape(B, M, -1), -1, ps.unsqueeze(-1)).squeeze(-1) > operation_score_thresh
        seed_any = pos.any(-1)
        terms = {
            "loss": total.detach(),
            "graspable": l_graspable.detach(), "view": l_view.detach(),
            "score": l_score.detach(), "angle": l_angle.detach(),
            "width": l_width.detach(), "tolerance": l_tol.detach(),
            "graspable_acc": (gl == graspable.long()).float().mean(),
            "graspable_frac": graspable.float().mean(),
            "op_samples": omask.sum(),
            # fraction of positive (seed, depth) whose predicted angle has a valid label there
            "angle_hit": hit_angle[pos].float().mean() if pos.any() else torch.tensor(0.0),
            # fraction of positive seeds whose best predicted (depth, angle) cell is a valid grasp
            "grid_hit": grid_hit[seed_any].float().mean() if seed_any.any() else torch.tensor(0.0),
        }
    return total, terms


# ----------------------------------------------------------------------------- segmentation loss


def seg_loss(pred: dict, labels: dict, points: torch.Tensor, fg_weight: float = 0.5,
             offset_weight: float = 0.5) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Segmentation net loss: 0.5 class-balanced CE (foreground) + 0.5 instance-balanced SmoothL1 (offsets).

    ``pred``: ``fg_logits (B, N, 2)``, ``center_offsets (B, N, 3)``; ``labels["instance"] (B, N)``
    (0 = background). The offset target of an object point is its instance's centroid (mean
    of that instance's points in the frame) minus the point. CE class weights are
    ``n / (2 n_c)`` per batch; each instance contributes equally to the offset term.
    """
    inst = labels["instance"].to(points.device).long()
    B, N = inst.shape
    fg = (inst > 0).long()
    n_fg = fg.sum().float()
    n_bg = (B * N) - n_fg
    cw = torch.stack([(B * N) / (2 * n_bg.clamp(min=1)), (B * N) / (2 * n_fg.clamp(min=1))]).float()
    l_fg = F.cross_entropy(pred["fg_logits"].reshape(-1, 2).float(), fg.reshape(-1), weight=cw)

    # instance centroids via scatter over (frame, instance) keys
    key = inst + (torch.arange(B, device=inst.device).unsqueeze(1) * (int(inst.max().item()) + 1))
    key = key.reshape(-1)
    n_keys = int(key.max().item()) + 1
    pts = points.reshape(-1, 3).float()
    cnt = torch.zeros(n_keys, device=pts.device).index_add_(0, key, torch.ones_like(key, dtype=torch.float32))
    csum = torch.zeros(n_keys, 3, device=pts.device).index_add_(0, key, pts)
    centre = csum / cnt.clamp(min=1).unsqueeze(-1)
    target = centre[key] - pts
    fgm = fg.reshape(-1).bool()
    if fgm.any():
        per_pt = F.smooth_l1_loss(pred["center_offsets"].reshape(-1, 3).float(), target, reduction="none",
                                  beta=0.01).sum(-1)
        w = 1.0 / cnt[key]
        n_inst = torch.unique(key[fgm]).numel()
        l_off = (per_pt * w)[fgm].sum() / n_inst
    else:
        l_off = pred["center_offsets"].sum() * 0.0
    total = fg_weight * l_fg + offset_weight * l_off
    with torch.no_grad():
        acc = (pred["fg_logits"].argmax(-1) == fg).float().mean()
    return total, {"loss": total.detach(), "fg": l_fg.detach(), "offset": l_off.detach(), "fg_acc": acc}


# ----------------------------------------------------------------------------- synthetic labels


def dummy_grasp_labels(points: torch.Tensor, num_grasp_points: int = 64, seed: int = 0,
                       dtype: torch.dtype = torch.float32) -> dict[str, torch.Tensor]:
    """Random but well-formed labels for ``points (B, N, 3)`` (tests and benchmarks only).

    Points with z < median are "objects"; grasp points are random object points; about 30 %
    of (view, angle, depth) entries get a positive score (<= ln(1.2 / 0.2)), widths in
    0.005 .. 0.1 m, tolerances in 0 .. 0.05 m.
    """
    g = torch.Generator().manual_seed(seed)
    B, N, _ = points.shape
    pts = points.detach().cpu()
    objectness = (pts[..., 2] < pts[..., 2].median(dim=1, keepdim=True).values).long()
    P = num_grasp_points
    gp = torch.empty(B, P, 3)
    for b in range(B):
        cand = torch.nonzero(objectness[b]).squeeze(-1)
        if cand.numel() == 0:
            cand = torch.arange(N)
        gp[b] = pts[b, cand[torch.randint(0, cand.numel(), (P,), generator=g)]]
    shape = (B, P, 300, 12, 4)
    pos = torch.rand(shape, generator=g) < 0.3
    scores = torch.where(pos, torch.rand(shape, generator=g) * float(np.log(1.2 / 0.2)), torch.zeros(shape))
    widths = 0.005 + torch.rand(shape, generator=g) * 0.095
    tol = torch.rand(shape, generator=g) * MAX_TOLERANCE_M
    return {
        "objectness": objectness,
        "grasp_points": gp,
        "grasp_points_valid": torch.ones(B, P, dtype=torch.bool),
        "grasp_scores": scores.to(dtype), "grasp_widths": widths.to(dtype), "grasp_tolerance": tol.to(dtype),
    }

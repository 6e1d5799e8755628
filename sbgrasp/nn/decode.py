"""Decode network predictions into GraspNet N x 17 grasp arrays (camera frame).

Per seed (GraspNet-baseline ``pred_decode``, with method.md's score and three changes that
the detector audit measured, see the README):

- **which (angle, depth)**: ``read="grid"`` (models trained with the dense score loss) takes
  the cell of the best predicted score over depth x angle; ``read="angle_head"`` (the
  original) takes the angle class of the angle logits per depth and the depth with the best
  score at that angle. ``per_depth=True`` emits one candidate per depth bin instead (its best
  angle by the same rule), so that a detector can keep, per seed, the best candidate that
  passes its collision checks;
- **width** = the prediction (the jaw opening, ``sbgrasp.grasp``), clamped to [0, 0.1] m;
  legacy checkpoints that regress the contact width decode ``1.2 x`` (``width_scale``);
- **which seeds**: those whose graspable argmax is 1 (``graspable_only``), topped up to
  ``min_seeds`` with the most probably graspable others when fewer pass (a hard threshold
  returns nothing on small parts); ``graspable_only=False`` keeps every seed (one grasp per
  seed, for AP evaluation);
- score = predicted score * graspable probability * tolerance / 0.05 (the tolerance is
  clamped at 0 first so two negatives cannot make a positive score);
- rotation from approach = -view[top view] and the angle (``sbgrasp.grasp.rotation_from_approach``);
- translation = the crop centre (the seed), height 0.02 m, object id -1.

Rows are sorted by descending score.
"""

from __future__ import annotations

import numpy as np
import torch

from sbgrasp.grasp import (DEPTH, DEPTH_BINS_M, GRASP_ARRAY_LEN, GRASP_HEIGHT_M, HEIGHT, MAX_WIDTH_M, OBJECT_ID,
                           ROT, SCORE, TRANS, WIDTH, generate_views, rotation_from_approach, sort_by_score)

MAX_TOLERANCE_M = 0.05
LEGACY_WIDTH_SCALE = 1.2
READ_MODES = ("grid", "angle_head")


def decode_options(config) -> dict:
    """The decoding switches that match how a model (``ModelConfig``) was trained."""
    legacy = getattr(config, "width_target", "opening") == "contact"
    return {"read": "grid" if getattr(config, "score_loss", "dense") == "dense" else "angle_head",
            "width_scale": LEGACY_WIDTH_SCALE if legacy else 1.0}


def _kept_seeds(prob1: torch.Tensor, graspable_only: bool, min_seeds: int) -> torch.Tensor:
    """(M,) bool: graspable seeds, topped up to ``min_seeds`` by graspable probability."""
    M = prob1.shape[0]
    if not graspable_only:
        return torch.ones(M, dtype=torch.bool, device=prob1.device)
    keep = prob1 > 0.5
    k = min(int(min_seeds), M)
    if int(keep.sum()) < k:
        keep = keep.clone()
        keep[torch.topk(prob1, k).indices] = True
    return keep


@torch.no_grad()
def decode_candidates(pred: dict, graspable_only: bool = True, use_tolerance: bool = True,
                      depth_bins_m=DEPTH_BINS_M, read: str = "grid", width_scale: float = 1.0,
                      min_seeds: int = 0, per_depth: bool = False) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per frame ``(grasps (n, 17) float64, seed (n,) int64)``, not sorted; see the module doc.

    With ``per_depth`` each kept seed gives D rows (one per depth bin), else one.
    """
    if read not in READ_MODES:
        raise ValueError(f"read must be one of {READ_MODES}, got {read!r}")
    score = pred["grasp_score"].float()  # (B, M, D, A)
    B, M, D, A = score.shape
    width = pred["grasp_width"].float()
    tol = pred["grasp_tolerance"].float()
    if read == "grid":
        a_all = score.argmax(-1)  # (B, M, D) best angle per depth by predicted score
    else:
        a_all = pred["grasp_angle_logits"].argmax(-1)
    ai = a_all.unsqueeze(-1)
    s_d = torch.gather(score, -1, ai).squeeze(-1)  # (B, M, D)
    w_d = torch.gather(width, -1, ai).squeeze(-1)
    t_d = torch.gather(tol, -1, ai).squeeze(-1)
    prob = torch.softmax(pred["graspable_logits"].float(), dim=-1)[..., 1]  # (B, M)
    s_d = s_d * prob.unsqueeze(-1)
    if use_tolerance:
        s_d = s_d * t_d.clamp_min(0.0) / MAX_TOLERANCE_M
    w_d = (float(width_scale) * w_d.double()).clamp(0.0, MAX_WIDTH_M)  # clamp in float64: 0.1 stays 0.1
    if per_depth:
        d_sel = torch.arange(D, device=score.device).view(1, 1, D).expand(B, M, D)
    else:
        d_sel = s_d.argmax(-1, keepdim=True)  # (B, M, 1)
    s = torch.gather(s_d, -1, d_sel)
    w = torch.gather(w_d, -1, d_sel)
    a = torch.gather(a_all, -1, d_sel)
    views = generate_views(pred["view_scores"].shape[-1])
    depth_bins = np.asarray(depth_bins_m, dtype=np.float64)
    K = d_sel.shape[-1]
    out = []
    for b in range(B):
        keep = _kept_seeds(prob[b], graspable_only, min_seeds).cpu().numpy()
        seeds = np.repeat(np.flatnonzero(keep), K)
        n = len(seeds)
        arr = np.zeros((n, GRASP_ARRAY_LEN), dtype=np.float64)
        if n:
            sel = (seeds, np.tile(np.arange(K), n // K))
            vi = pred["top_view_inds"][b].cpu().numpy()[seeds]
            angle = a[b].cpu().numpy()[sel].astype(np.float64) * np.pi / A
            R = rotation_from_approach(-views[vi], angle).reshape(n, 9)
            arr[:, SCORE] = s[b].cpu().double().numpy()[sel]
            arr[:, WIDTH] = w[b].cpu().double().numpy()[sel]
            arr[:, HEIGHT] = GRASP_HEIGHT_M
            arr[:, DEPTH] = depth_bins[d_sel[b].cpu().numpy()[sel]]
            arr[:, ROT] = R
            arr[:, TRANS] = pred["crop_xyz"][b].cpu().double().numpy()[seeds]
            arr[:, OBJECT_ID] = -1
        out.append((arr, seeds.astype(np.int64)))
    return out


def best_per_seed(grasps: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """The highest-scored row of each seed (rows of ``grasps`` (n, 17) labelled by ``seeds`` (n,))."""
    g = np.asarray(grasps, dtype=np.float64).reshape(-1, GRASP_ARRAY_LEN)
    if len(g) == 0:
        return g
    order = np.lexsort((-g[:, SCORE], seeds))  # by seed, best score first
    first = np.ones(len(order), dtype=bool)
    first[1:] = seeds[order][1:] != seeds[order][:-1]
    return g[order[first]]


@torch.no_grad()
def decode_predictions(pred: dict, graspable_only: bool = True, use_tolerance: bool = True,
                       depth_bins_m=DEPTH_BINS_M, read: str = "grid", width_scale: float = 1.0,
                       min_seeds: int = 0) -> list[np.ndarray]:
    """One ``(n_b, 17)`` float64 array per frame, one grasp per kept seed, sorted by score."""
    return [sort_by_score(g) for g, _ in decode_candidates(pred, graspable_only, use_tolerance, depth_bins_m,
                                                             read, width_scale, min_seeds)]

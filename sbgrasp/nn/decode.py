"""Decode network predictions into GraspNet N x 17 grasp arrays (camera frame).

Per seed (GraspNet-baseline ``pred_decode``, with method.md's score):

- angle class = argmax of the angle logits, per depth; angle = class * pi / 12;
- score, width, tolerance are read at that angle; depth = the depth bin with the best score;
- width = 1.2 * prediction, clamped to [0, 0.1] m;
- seeds whose graspable argmax is 0 are dropped (``graspable_only``);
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
WIDTH_SCALE = 1.2


@torch.no_grad()
def decode_predictions(pred: dict, graspable_only: bool = True, use_tolerance: bool = True,
                       depth_bins_m=DEPTH_BINS_M) -> list[np.ndarray]:
    """One ``(n_b, 17)`` float64 array per frame from a ``GraspNetModel`` prediction dict."""
    score = pred["grasp_score"].float()  # (B, M, D, A)
    B, M, D, A = score.shape
    ang_cls = pred["grasp_angle_logits"].argmax(-1, keepdim=True)  # (B, M, D, 1)
    s = torch.gather(score, -1, ang_cls).squeeze(-1)  # (B, M, D)
    w = torch.gather(pred["grasp_width"].float(), -1, ang_cls).squeeze(-1)
    t = torch.gather(pred["grasp_tolerance"].float(), -1, ang_cls).squeeze(-1)
    d_cls = s.argmax(-1, keepdim=True)  # (B, M, 1)
    s = torch.gather(s, -1, d_cls).squeeze(-1)
    w = torch.gather(w, -1, d_cls).squeeze(-1)
    t = torch.gather(t, -1, d_cls).squeeze(-1)
    a = torch.gather(ang_cls.squeeze(-1), -1, d_cls).squeeze(-1)  # (B, M)
    d_cls = d_cls.squeeze(-1)
    w = (WIDTH_SCALE * w).clamp(0.0, MAX_WIDTH_M)
    prob = torch.softmax(pred["graspable_logits"].float(), dim=-1)
    graspable = prob.argmax(-1) == 1
    s = s * prob[..., 1]
    if use_tolerance:
        s = s * t.clamp_min(0.0) / MAX_TOLERANCE_M
    views = generate_views(pred["view_scores"].shape[-1])
    depth_bins = np.asarray(depth_bins_m, dtype=np.float64)
    out = []
    for b in range(B):
        keep = graspable[b] if graspable_only else torch.ones(M, dtype=torch.bool, device=s.device)
        k = keep.cpu().numpy()
        n = int(k.sum())
        arr = np.zeros((n, GRASP_ARRAY_LEN), dtype=np.float64)
        if n:
            vi = pred["top_view_inds"][b].cpu().numpy()[k]
            angle = a[b].cpu().numpy()[k].astype(np.float64) * np.pi / A
            R = rotation_from_approach(-views[vi], angle).reshape(n, 9)
            arr[:, SCORE] = s[b].cpu().double().numpy()[k]
            arr[:, WIDTH] = w[b].cpu().double().numpy()[k]
            arr[:, HEIGHT] = GRASP_HEIGHT_M
            arr[:, DEPTH] = depth_bins[d_cls[b].cpu().numpy()[k]]
            arr[:, ROT] = R
            arr[:, TRANS] = pred["crop_xyz"][b].cpu().double().numpy()[k]
            arr[:, OBJECT_ID] = -1
        out.append(sort_by_score(arr))
    return out

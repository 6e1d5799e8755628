"""Inference seed strategies: plain seeds, Foreground Sampling (FS), Object Balanced Sampling (OBS).

- ``plain``: the M encoder seeds (SA2 centres), as trained.
- ``fs``: FPS of M points over all foreground points (segmentation net's fg class).
- ``obs``: M // K points by FPS inside each of the K instance masks (masks ordered by size,
  smallest first; the remainder goes to the last, largest mask; a mask with fewer points
  than its share gives all its points and passes the shortfall on to the next masks, so
  the total stays M).

For FS / OBS the seed features are interpolated from the M encoder seeds by 3-NN inverse
distance (method.md: "interpolate the M seed features onto all N points"; interpolating
only at the chosen points gives the same values) and the heads run on them. With no mask
(K = 0) or no foreground point, both fall back to plain seeds.

``predict_with_sampling(model, points, strategy, seg_model=None)`` returns the model's
prediction dict (see ``GraspNetModel``) with ``seed_inds`` indexing ``points`` and
``strategy_used (B,)`` = 0 plain / 1 fs / 2 obs per frame.
"""

from __future__ import annotations

import torch

from sbgrasp.nn.pointops import furthest_point_sample, interpolate_features

STRATEGIES = ("plain", "fs", "obs")


def _fps_subset(points: torch.Tensor, subset: torch.Tensor, m: int) -> torch.Tensor:
    """``m`` FPS indices (into ``points``) from the index set ``subset`` (repeats if ``m`` > size)."""
    if m <= 0:
        return subset[:0]
    sel = furthest_point_sample(points[subset].unsqueeze(0), m)[0]
    return subset[sel]


def foreground_sample(points: torch.Tensor, fg_mask: torch.Tensor, m: int) -> torch.Tensor | None:
    """FS: ``m`` indices into ``points (N, 3)`` by FPS over ``fg_mask (N,)``; None when no foreground."""
    fg = torch.nonzero(fg_mask).squeeze(-1)
    if fg.numel() == 0:
        return None
    return _fps_subset(points, fg, m)


def object_balanced_sample(points: torch.Tensor, instance: torch.Tensor, m: int) -> torch.Tensor | None:
    """OBS: ``m`` indices into ``points (N, 3)`` balanced over the instances of ``instance (N,)``
    (-1 = background); None when there is no instance (K = 0)."""
    ids = torch.unique(instance[instance >= 0])
    K = ids.numel()
    if K == 0:
        return None
    masks = [torch.nonzero(instance == i).squeeze(-1) for i in ids.tolist()]
    masks.sort(key=lambda t: t.numel())  # smallest first: shortfalls flow to larger masks
    quotas = [m // K] * K
    quotas[-1] += m - sum(quotas)
    chosen = []
    carry = 0
    for k, idx in enumerate(masks):
        want = quotas[k] + carry
        take = min(want, idx.numel()) if k < K - 1 else want
        carry = want - take
        chosen.append(_fps_subset(points, idx, take))
    out = torch.cat(chosen)
    return out


@torch.no_grad()
def predict_with_sampling(model, points: torch.Tensor, strategy: str = "plain", seg_model=None,
                          seg_labels: list[torch.Tensor] | None = None,
                          graspable_only: bool = False, min_seeds: int = 0,
                          view_weights: torch.Tensor | None = None,
                          cluster: dict | None = None) -> dict[str, torch.Tensor]:
    """Run ``model`` (a ``GraspNetModel``) on ``points (B, N, 3)`` with the given seed strategy.

    ``seg_model`` (a ``SegNet``) is needed for fs / obs unless ``seg_labels`` (per-frame
    ``(N,)`` instance labels, -1 = background) are given. ``graspable_only`` is passed to
    ``GraspNetModel.predict`` (crop only the seeds predicted graspable), and so is
    ``view_weights (B, V)`` (the top view maximises view score x weight). ``cluster`` (OBS):
    keywords for ``SegNet.segment`` (``max_seeds`` / ``max_votes`` of the mean shift).
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown sampling strategy {strategy!r}; expected one of {STRATEGIES}")
    if strategy != "plain" and seg_labels is None and seg_model is None:
        raise ValueError(f"strategy {strategy!r} needs a segmentation model or seg_labels")
    enc = model.encode(points)
    seed_xyz, seed_feats, seed_inds = enc["seed_xyz"], enc["seed_features"], enc["seed_inds"]
    B, M = seed_inds.shape
    used = torch.zeros(B, dtype=torch.long, device=points.device)
    if strategy != "plain":
        fg_masks = None
        if seg_labels is None:
            seg_pred = seg_model(points, sa1_grouping=enc.get("sa1_grouping"))  # SA1 FPS / ball query shared
            fg_masks = seg_pred["fg_logits"].argmax(-1) == 1
            if strategy == "obs":
                seg_labels = seg_model.segment(points, seg_pred, **(cluster or {}))
        new_inds = seed_inds.clone()
        for b in range(B):
            if strategy == "fs":
                fg = fg_masks[b] if fg_masks is not None else seg_labels[b].to(points.device) >= 0
                sel = foreground_sample(points[b], fg, M)
            else:
                sel = object_balanced_sample(points[b], seg_labels[b].to(points.device), M)
            if sel is not None:
                new_inds[b] = sel
                used[b] = 1 if strategy == "fs" else 2
        if bool((used > 0).any()):
            new_xyz = torch.gather(points, 1, new_inds.unsqueeze(-1).expand(B, M, 3))
            new_feats = interpolate_features(new_xyz, seed_xyz, seed_feats)
            keep = (used == 0).view(B, 1, 1)
            seed_xyz = torch.where(keep, seed_xyz, new_xyz)
            seed_feats = torch.where(keep, seed_feats, new_feats)
            seed_inds = new_inds
    out = model.predict(points, seed_xyz, seed_feats, graspable_only=graspable_only, min_seeds=min_seeds,
                        view_weights=view_weights)
    out["seed_inds"] = seed_inds
    out["strategy_used"] = used
    return out

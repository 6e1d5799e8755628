"""Instance segmentation network for Object Balanced Sampling, and mean-shift clustering.

``SegNet(config)``: the point encoder (SA1 -> PT -> SA2 -> PT) plus two feature-propagation
layers (SA2 -> SA1 centres -> all N points), then two heads: foreground (2 classes) and
centre offset (3, metres). ``forward(points (B, N, 3))`` returns

- ``fg_logits (B, N, 2)``: class 1 = object (foreground)
- ``center_offsets (B, N, 3)``: predicted (object centroid - point), metres

``SegNet.segment(points)`` runs the net and clusters each frame: a list of ``(N,)`` int64
labels, -1 = background / dropped, 0..K-1 = instances.

Clustering (``mean_shift_cluster``): Gaussian mean shift on the votes ``xyz + offset`` of the
foreground points (sigma 0.02 m, up to 10 iterations, a seed stops once it moves < 10 um) from up to ``max_seeds`` evenly strided
seeds, modes merged greedily within 0.05 m (densest first), every foreground point assigned
to its nearest mode, clusters under 10 points dropped.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from sbgrasp.nn.encoder import make_encoder, shared_mlp1d
from sbgrasp.nn.pointops import interpolate_features, pairwise_distance


class FeaturePropagation(nn.Module):
    """3-NN interpolation of coarse features onto fine points, concatenated with the fine skip features, MLP."""

    def __init__(self, in_channels: int, skip_channels: int, mlp: Sequence[int]):
        super().__init__()
        self.mlp = shared_mlp1d([in_channels + skip_channels, *mlp])
        self.out_channels = int(mlp[-1])

    def forward(self, fine_xyz, coarse_xyz, coarse_feats, skip_feats=None):
        x = interpolate_features(fine_xyz, coarse_xyz, coarse_feats)
        if skip_feats is not None:
            x = torch.cat([x, skip_feats], dim=1)
        return self.mlp(x)


class SegNet(nn.Module):
    def __init__(self, config):
        super().__init__()
        self.config = config
        self.encoder = make_encoder(config)
        c1 = self.encoder.sa1.out_channels
        c2 = self.encoder.out_channels
        self.fp1 = FeaturePropagation(c2, c1, config.seg_fp1_mlp)
        self.fp2 = FeaturePropagation(self.fp1.out_channels, 0, config.seg_fp2_mlp)
        c = self.fp2.out_channels
        h = config.seg_head_hidden
        self.fg_head = shared_mlp1d([c, h, 2], last_act=False)
        self.offset_head = shared_mlp1d([c, h, 3], last_act=False)

    def forward(self, points: torch.Tensor, sa1_grouping=None) -> dict[str, torch.Tensor]:
        """``sa1_grouping``: the grasp net's SA1 grouping on the same ``points``
        (:class:`sbgrasp.nn.encoder.BallGrouping`), reused when it serves (same answer, less work)."""
        enc = self.encoder(points, sa1_grouping)
        f1 = self.fp1(enc["sa1_xyz"], enc["seed_xyz"], enc["seed_features"], enc["sa1_features"])
        f0 = self.fp2(points, enc["sa1_xyz"], f1, None)
        return {"fg_logits": self.fg_head(f0).transpose(1, 2),
                "center_offsets": self.offset_head(f0).transpose(1, 2)}

    @torch.no_grad()
    def segment(self, points: torch.Tensor, pred: dict | None = None, max_seeds: int | None = None,
                max_votes: int = 4096) -> list[torch.Tensor]:
        """Instance labels per frame (list of ``(N,)`` int64; -1 = background). ``max_seeds``
        (default ``config.ms_max_seeds``) / ``max_votes``: the mean shift's caps (see
        :func:`mean_shift_cluster`)."""
        if pred is None:
            pred = self.forward(points)
        cfg = self.config
        out = []
        for b in range(points.shape[0]):
            fg = pred["fg_logits"][b].argmax(-1) == 1
            labels = torch.full((points.shape[1],), -1, dtype=torch.long, device=points.device)
            if fg.any():
                votes = points[b, fg] + pred["center_offsets"][b, fg]
                labels[fg] = mean_shift_cluster(votes, sigma=cfg.ms_sigma_m, iters=cfg.ms_iters,
                                                merge_radius=cfg.ms_merge_radius_m, min_points=cfg.ms_min_points,
                                                max_seeds=cfg.ms_max_seeds if max_seeds is None else int(max_seeds),
                                                max_votes=int(max_votes))
            out.append(labels)
        return out


def _gaussian_weights(a: torch.Tensor, b: torch.Tensor, b_sq: torch.Tensor, inv: float) -> torch.Tensor:
    """``exp(-|a_i - b_j|^2 inv)``, ``(S, n)``, by the matrix-product form of the squared
    distance (``b_sq = |b_j|^2``; coordinates centred by the caller), computed in place."""
    d2 = torch.addmm((a * a).sum(-1, keepdim=True) + b_sq[None], a, b.T, alpha=-2.0)
    return d2.clamp_min_(0.0).mul_(-inv).exp_()


@torch.no_grad()
def mean_shift_cluster(votes: torch.Tensor, sigma: float = 0.02, iters: int = 10, merge_radius: float = 0.05,
                       min_points: int = 10, max_seeds: int = 512, max_votes: int = 4096,
                       tol_m: float = 1e-5) -> torch.Tensor:
    """Cluster ``votes (n, 3)``: labels ``(n,)`` int64, -1 for dropped points, else 0..K-1.

    Seeds = every ``ceil(n / max_seeds)``-th vote; each seed moves to the Gaussian-weighted
    mean of the votes (``exp(-d^2 / (2 sigma^2))``; at most ``max_votes`` evenly strided votes
    are used as the density sample) for ``iters`` iterations, or until it moves less than
    ``tol_m`` (metres; a converged seed stays put); modes are merged greedily within
    ``merge_radius``, densest first; each vote goes to the nearest kept mode; clusters with
    fewer than ``min_points`` votes are dropped and the rest renumbered by size (largest 0).
    """
    n = votes.shape[0]
    dev = votes.device
    if n == 0:
        return torch.zeros(0, dtype=torch.long, device=dev)
    v = votes.float()
    v = v - v.mean(dim=0, keepdim=True)  # small coordinates for the matrix-product distances
    sample = v[:: max(1, -(-n // max_votes))]
    sample_sq = (sample * sample).sum(-1)
    seeds = v[:: max(1, -(-n // max_seeds))].clone()
    inv = 1.0 / (2.0 * sigma * sigma)
    active = torch.arange(seeds.shape[0], device=dev)
    for _ in range(iters):
        if active.numel() == 0:
            break
        cur = seeds[active]
        w = _gaussian_weights(cur, sample, sample_sq, inv)  # (S', n')
        new = (w @ sample) / w.sum(-1, keepdim=True).clamp_min(1e-12)
        seeds[active] = new
        active = active[(new - cur).norm(dim=-1) >= tol_m]
    density = _gaussian_weights(seeds, sample, sample_sq, inv).sum(-1)
    order = torch.argsort(density, descending=True)
    seeds = seeds[order]
    dmat = pairwise_distance(seeds[None], seeds[None])[0]
    keep: list[int] = []
    close = (dmat < merge_radius).cpu()
    alive_c = torch.ones(seeds.shape[0], dtype=torch.bool)
    for i in range(seeds.shape[0]):
        if alive_c[i]:
            keep.append(i)
            alive_c &= ~close[i]
    modes = seeds[keep]  # (K, 3)
    assign = pairwise_distance(v[None], modes[None])[0].argmin(-1)  # (n,)
    sizes = torch.bincount(assign, minlength=modes.shape[0])
    ok = sizes >= min_points
    rank = torch.argsort(sizes, descending=True)
    new_id = torch.full((modes.shape[0],), -1, dtype=torch.long, device=dev)
    k = 0
    for j in rank.tolist():
        if ok[j]:
            new_id[j] = k
            k += 1
    return new_id[assign]

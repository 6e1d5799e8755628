"""Point encoder: set abstraction (PointNet++) + Point Transformer blocks.

Paper preset (method.md): SA1 (2048 centres, r 0.04, 64 samples, MLP 3-64-64-128)
-> Point Transformer (d 128, k 16) -> SA2 (1024 centres, r 0.10, 32 samples, MLP
128-128-128-256) -> Point Transformer (d 256, k 16). The SA2 centres are the M seeds.
No feature propagation (the segmentation net adds it, see ``segnet``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import nn

from sbgrasp.nn.pointops import ball_query, furthest_point_sample, gather_features, gather_points, knn


def max_last(x: torch.Tensor) -> torch.Tensor:
    """Max over the last axis; ``amax`` when no gradient is needed (faster forward), else
    ``max`` (whose index-based backward is several times faster than ``amax``'s on CPU)."""
    if torch.is_grad_enabled() and x.requires_grad:
        return x.max(dim=-1)[0]
    return x.amax(dim=-1)


def shared_mlp2d(channels: Sequence[int], last_act: bool = True) -> nn.Sequential:
    """Conv2d(1x1) + BN + ReLU stack over ``channels`` (ReLU/BN on every layer unless ``last_act`` is False)."""
    layers: list[nn.Module] = []
    for i in range(len(channels) - 1):
        layers.append(nn.Conv2d(channels[i], channels[i + 1], 1, bias=False))
        if i < len(channels) - 2 or last_act:
            layers += [nn.BatchNorm2d(channels[i + 1]), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def shared_mlp1d(channels: Sequence[int], last_act: bool = True) -> nn.Sequential:
    """Conv1d(1) + BN + ReLU stack; the last layer is plain linear (with bias) if ``last_act`` is False."""
    layers: list[nn.Module] = []
    for i in range(len(channels) - 1):
        act = i < len(channels) - 2 or last_act
        layers.append(nn.Conv1d(channels[i], channels[i + 1], 1, bias=not act))
        if act:
            layers += [nn.BatchNorm1d(channels[i + 1]), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


@dataclass(frozen=True)
class BallGrouping:
    """A set abstraction's FPS centres and ball-query neighbours on one cloud: ``inds (B, S)``,
    ``idx (B, S, nsample)`` (into the cloud), for ``radius`` (metres) and ``nsample``. FPS is
    greedy from index 0, so the first ``s`` centres of an ``S``-centre grouping are the
    ``s``-centre FPS; the rows of the ball query are per centre: another set abstraction on the
    same cloud with the same radius and sample count and ``npoint <= S`` reuses the prefix."""

    inds: torch.Tensor
    idx: torch.Tensor
    radius: float
    nsample: int

    def serves(self, npoint: int, radius: float, nsample: int) -> bool:
        return self.radius == radius and self.nsample == nsample and self.inds.shape[1] >= npoint


class SetAbstraction(nn.Module):
    """PointNet++ set abstraction: FPS centres, ball query, shared MLP on [xyz/r, features], max-pool.

    forward(xyz (B, N, 3), features (B, C, N) or None) ->
        new_xyz (B, npoint, 3), new_features (B, mlp[-1], npoint), inds (B, npoint) into N.
    Grouped xyz are centred and divided by the radius (GraspNet's ``normalize_xyz``).
    """

    def __init__(self, npoint: int, radius: float, nsample: int, in_channels: int, mlp: Sequence[int]):
        super().__init__()
        self.npoint, self.radius, self.nsample = int(npoint), float(radius), int(nsample)
        self.mlp = shared_mlp2d([in_channels + 3, *mlp])
        self.out_channels = int(mlp[-1])

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None = None,
                grouping: BallGrouping | None = None):
        """``grouping``: the FPS / ball query of another set abstraction on the same ``xyz``,
        reused when it serves this one (:meth:`BallGrouping.serves`); see :meth:`group`."""
        inds, idx = self.group(xyz, grouping)
        new_xyz = gather_points(xyz, inds)
        grouped = (gather_points(xyz, idx) - new_xyz.unsqueeze(2)) / self.radius  # (B, S, ns, 3)
        grouped = grouped.permute(0, 3, 1, 2)  # (B, 3, S, ns)
        if features is not None:
            grouped = torch.cat([grouped, gather_features(features, idx)], dim=1)
        out = max_last(self.mlp(grouped))  # (B, C', S)
        return new_xyz, out, inds

    @torch.no_grad()
    def group(self, xyz: torch.Tensor, grouping: BallGrouping | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """FPS centres ``(B, npoint)`` and ball-query neighbours ``(B, npoint, nsample)`` of ``xyz``."""
        if grouping is not None and grouping.serves(self.npoint, self.radius, self.nsample):
            return grouping.inds[:, :self.npoint], grouping.idx[:, :self.npoint]
        inds = furthest_point_sample(xyz, self.npoint)
        return inds, ball_query(xyz, gather_points(xyz, inds), self.radius, self.nsample)  # (B, S, ns)


class PointTransformerLayer(nn.Module):
    """Vector self-attention over the k nearest neighbours (Zhao et al. 2021).

    y_i = sum_j softmax_j(gamma(q_i - k_j + delta_ij)) * (v_j + delta_ij),
    delta_ij = theta(p_i - p_j) with theta an MLP 3-d-d and gamma an MLP d-d-d;
    the softmax runs over the neighbours, per channel.
    """

    def __init__(self, dim: int, k: int = 16):
        super().__init__()
        self.k = int(k)
        self.to_qkv = nn.Conv1d(dim, 3 * dim, 1, bias=False)
        self.pos_mlp = nn.Sequential(nn.Conv2d(3, dim, 1, bias=False), nn.BatchNorm2d(dim), nn.ReLU(inplace=True),
                                     nn.Conv2d(dim, dim, 1))
        self.attn_mlp = nn.Sequential(nn.Conv2d(dim, dim, 1, bias=False), nn.BatchNorm2d(dim), nn.ReLU(inplace=True),
                                      nn.Conv2d(dim, dim, 1))

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor, nn_idx: torch.Tensor | None = None) -> torch.Tensor:
        if nn_idx is None:
            nn_idx = knn(xyz, xyz, self.k)[1]  # (B, n, k)
        q, k, v = self.to_qkv(feats).chunk(3, dim=1)  # (B, d, n)
        rel = (xyz.unsqueeze(2) - gather_points(xyz, nn_idx)).permute(0, 3, 1, 2)  # (B, 3, n, k)
        delta = self.pos_mlp(rel)  # (B, d, n, k)
        kj = gather_features(k, nn_idx)  # (B, d, n, k)
        vj = gather_features(v, nn_idx)
        w = self.attn_mlp(q.unsqueeze(-1) - kj + delta)
        w = torch.softmax(w, dim=-1)
        return (w * (vj + delta)).sum(-1)  # (B, d, n)


class PointTransformerBlock(nn.Module):
    """Residual block: Linear-BN-ReLU -> PointTransformerLayer -> BN-ReLU -> Linear-BN, + input, ReLU."""

    def __init__(self, dim: int, k: int = 16):
        super().__init__()
        self.k = int(k)
        self.lin_in = nn.Sequential(nn.Conv1d(dim, dim, 1, bias=False), nn.BatchNorm1d(dim), nn.ReLU(inplace=True))
        self.attn = PointTransformerLayer(dim, k)
        self.post = nn.Sequential(nn.BatchNorm1d(dim), nn.ReLU(inplace=True), nn.Conv1d(dim, dim, 1, bias=False),
                                  nn.BatchNorm1d(dim))
        self.act = nn.ReLU(inplace=True)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        y = self.attn(xyz, self.lin_in(feats))
        return self.act(feats + self.post(y))


class PointEncoder(nn.Module):
    """SA1 -> PT -> SA2 -> PT. ``forward(points (B, N, 3))`` returns a dict:

    - ``sa1_xyz (B, S1, 3)``, ``sa1_features (B, C1, S1)``, ``sa1_inds (B, S1)`` (into N)
    - ``seed_xyz (B, M, 3)``, ``seed_features (B, C, M)``, ``seed_inds (B, M)`` (into N)
    - ``sa1_grouping``: SA1's :class:`BallGrouping` (FPS centres and neighbours)
    """

    def __init__(self, sa1_npoint: int, sa1_radius: float, sa1_nsample: int, sa1_mlp: Sequence[int],
                 sa2_npoint: int, sa2_radius: float, sa2_nsample: int, sa2_mlp: Sequence[int],
                 transformer_k: int = 16, use_transformer: bool = True):
        super().__init__()
        self.sa1 = SetAbstraction(sa1_npoint, sa1_radius, sa1_nsample, 0, sa1_mlp)
        self.pt1 = PointTransformerBlock(self.sa1.out_channels, transformer_k) if use_transformer else None
        self.sa2 = SetAbstraction(sa2_npoint, sa2_radius, sa2_nsample, self.sa1.out_channels, sa2_mlp)
        self.pt2 = PointTransformerBlock(self.sa2.out_channels, transformer_k) if use_transformer else None
        self.out_channels = self.sa2.out_channels

    def forward(self, points: torch.Tensor, sa1_grouping: BallGrouping | None = None) -> dict:
        """``sa1_grouping``: another encoder's ``sa1_grouping`` on the same ``points`` (reused by
        SA1 when it serves: the seg net's SA1 is a prefix of the grasp net's)."""
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
        g1 = BallGrouping(*self.sa1.group(points, sa1_grouping), self.sa1.radius, self.sa1.nsample)
        xyz1, f1, i1 = self.sa1(points, None, g1)
        if self.pt1 is not None:
            f1 = self.pt1(xyz1, f1)
        xyz2, f2, i2 = self.sa2(xyz1, f1)
        if self.pt2 is not None:
            f2 = self.pt2(xyz2, f2)
        return {
            "sa1_xyz": xyz1, "sa1_features": f1, "sa1_inds": i1,
            "sa1_grouping": g1,
            "seed_xyz": xyz2, "seed_features": f2, "seed_inds": torch.gather(i1, 1, i2),
        }


def make_encoder(cfg) -> PointEncoder:
    """The :class:`PointEncoder` of a model config (:class:`sbgrasp.nn.models.ModelConfig`: its
    ``sa1_*``, ``num_seeds``, ``sa2_*`` and ``transformer_*`` fields); shared by the grasp and seg nets."""
    return PointEncoder(cfg.sa1_npoint, cfg.sa1_radius_m, cfg.sa1_nsample, cfg.sa1_mlp,
                        cfg.num_seeds, cfg.sa2_radius_m, cfg.sa2_nsample, cfg.sa2_mlp,
                        cfg.transformer_k, cfg.use_transformer)

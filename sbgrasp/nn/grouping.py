"""Cylinder grouping of the input cloud around grasp points.

``CylinderGrouping`` covers both the baseline crop (one radius, 0.05 m, no gate) and
Multi-scale Cylinder Grouping (MsCG: radii 0.02 / 0.04 / 0.06 / 0.08 m, fused by a linear
Conv1d 4C -> C, plus the gated seed feature ``sigmoid(Conv1d(seed)) * seed``).

Per scale and depth bin: the ``nsample`` points inside the cylinder ``y^2 + z^2 < r^2``,
``hmin < x < hmax`` (gripper frame, x = approach), taken from the full N-point input,
centred and rotated into the gripper frame (not divided by r), xyz only; a shared MLP
3-64-128-256 (BN, ReLU; one per scale) and a max-pool over the samples.

forward(points (B, N, 3), centers (B, M, 3), rot (B, M, 3, 3), seed_features (B, C, M) or None)
    -> crop features (B, C, M, D) with D = len(hmaxs).
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from sbgrasp.grasp import DEPTH_BINS_M
from sbgrasp.nn.encoder import max_last, shared_mlp2d
from sbgrasp.nn.pointops import multi_cylinder_query


class CylinderGrouping(nn.Module):
    def __init__(
        self,
        radii: Sequence[float] = (0.02, 0.04, 0.06, 0.08),
        hmin: float = -0.02,
        hmaxs: Sequence[float] = DEPTH_BINS_M,
        nsample: int = 64,
        mlp: Sequence[int] = (64, 128, 256),
        seed_channels: int = 256,
        gate: bool = True,
    ):
        super().__init__()
        self.radii = tuple(float(r) for r in radii)
        self.hmin = float(hmin)
        self.hmaxs = tuple(float(h) for h in hmaxs)
        self.nsample = int(nsample)
        self.out_channels = int(mlp[-1])
        self.mlps = nn.ModuleList([shared_mlp2d([3, *mlp]) for _ in self.radii])
        multi = len(self.radii) > 1
        self.fuse = nn.Conv1d(len(self.radii) * self.out_channels, self.out_channels, 1) if multi else None
        if gate and seed_channels != self.out_channels:
            raise ValueError(f"gate needs crop channels ({self.out_channels}) == seed channels ({seed_channels})")
        self.gate = nn.Conv1d(seed_channels, seed_channels, 1) if gate else None

    infer_chunk = 128  # seeds per chunk when no gradient is needed (smaller tensors, ~20 % faster on CPU)

    def forward(self, points: torch.Tensor, centers: torch.Tensor, rot: torch.Tensor,
                seed_features: torch.Tensor | None = None) -> torch.Tensor:
        M = centers.shape[1]
        if not torch.is_grad_enabled() and M > self.infer_chunk:
            ch = self.infer_chunk
            return torch.cat([self._forward(points, centers[:, i:i + ch], rot[:, i:i + ch],
                                            None if seed_features is None else seed_features[:, :, i:i + ch])
                              for i in range(0, M, ch)], dim=2)
        return self._forward(points, centers, rot, seed_features)

    def _forward(self, points, centers, rot, seed_features):
        B, M = centers.shape[:2]
        D = len(self.hmaxs)
        _, local = multi_cylinder_query(points, centers, rot, self.radii, self.hmin, self.hmaxs, self.nsample,
                                        return_local=True)  # (B, M, R, D, ns, 3)
        local = local.to(points.dtype)
        feats = []
        for ri, mlp in enumerate(self.mlps):
            g = local[:, :, ri].reshape(B, M * D, self.nsample, 3).permute(0, 3, 1, 2)  # (B, 3, M*D, ns)
            feats.append(max_last(mlp(g)))  # (B, C, M*D)
        x = torch.cat(feats, dim=1)
        if self.fuse is not None:
            x = self.fuse(x)
        x = x.view(B, self.out_channels, M, D)
        if self.gate is not None:
            if seed_features is None:
                raise ValueError("the gated grouping needs seed_features")
            g = torch.sigmoid(self.gate(seed_features)) * seed_features  # (B, C, M)
            x = x + g.unsqueeze(-1)
        return x

"""Approach head (graspable + 300 view scores) and operation / tolerance heads.

Shapes (M seeds, V views, D depth bins, A in-plane angle bins):

- ``ApproachHead(seed_features (B, C, M))`` -> ``graspable_logits (B, M, 2)``, ``view_scores (B, M, V)``
- ``OperationHead(crop_features (B, C, M, D))`` -> ``grasp_score``, ``grasp_angle_logits``,
  ``grasp_width`` each ``(B, M, D, A)``; ``ToleranceHead`` -> ``grasp_tolerance (B, M, D, A)``.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from sbgrasp.grasp import NUM_ANGLES, NUM_VIEWS, generate_views


class ApproachHead(nn.Module):
    """Conv1d C-C (BN, ReLU), C-(2+V) (BN, ReLU), (2+V)-(2+V). Channels 0-1 graspable logits, 2.. view scores."""

    def __init__(self, in_channels: int = 256, hidden: int = 256, num_views: int = NUM_VIEWS):
        super().__init__()
        self.num_views = int(num_views)
        out = 2 + self.num_views
        self.net = nn.Sequential(
            nn.Conv1d(in_channels, hidden, 1), nn.BatchNorm1d(hidden), nn.ReLU(inplace=True),
            nn.Conv1d(hidden, out, 1), nn.BatchNorm1d(out), nn.ReLU(inplace=True),
            nn.Conv1d(out, out, 1),
        )
        self.register_buffer("views", torch.from_numpy(generate_views(self.num_views)).float(), persistent=False)

    def forward(self, seed_features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.net(seed_features).transpose(1, 2)  # (B, M, 2+V)
        return x[..., :2], x[..., 2:]


def rotation_from_approach_torch(approach: torch.Tensor, angle: torch.Tensor | float = 0.0) -> torch.Tensor:
    """Torch twin of ``sbgrasp.grasp.rotation_from_approach`` for ``approach (..., 3)`` -> ``(..., 3, 3)``."""
    x = approach / approach.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    y = torch.stack([-x[..., 1], x[..., 0], torch.zeros_like(x[..., 0])], dim=-1)
    ny = y.norm(dim=-1, keepdim=True)
    fallback = torch.tensor([0.0, 1.0, 0.0], dtype=x.dtype, device=x.device).expand_as(y)
    y = torch.where(ny < 1e-9, fallback, y / ny.clamp_min(1e-12))
    z = torch.cross(x, y, dim=-1)
    R0 = torch.stack([x, y, z], dim=-1)
    t = torch.as_tensor(angle, dtype=x.dtype, device=x.device).expand(x.shape[:-1])
    c, s = torch.cos(t), torch.sin(t)
    o, l = torch.zeros_like(t), torch.ones_like(t)
    Rx = torch.stack([torch.stack([l, o, o], -1), torch.stack([o, c, -s], -1), torch.stack([o, s, c], -1)], -2)
    return R0 @ Rx


def top_view(view_scores: torch.Tensor, views: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Best view per seed: ``inds (B, M)`` and the gripper rotation (angle 0) for approach = -view, ``(B, M, 3, 3)``."""
    inds = view_scores.argmax(dim=-1)
    return inds, rotation_from_approach_torch(-views[inds])


class OperationHead(nn.Module):
    """Per (seed, depth): Conv1d C-h1-h2-3A -> scores, angle logits, widths (each A)."""

    def __init__(self, in_channels: int = 256, hidden: Sequence[int] = (128, 128), num_angles: int = NUM_ANGLES):
        super().__init__()
        self.num_angles = int(num_angles)
        self.net = _head(in_channels, hidden, 3 * self.num_angles)

    def forward(self, crop_features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        B, C, M, D = crop_features.shape
        A = self.num_angles
        x = self.net(crop_features.reshape(B, C, M * D)).view(B, 3, A, M, D).permute(0, 1, 3, 4, 2)
        return x[:, 0], x[:, 1], x[:, 2]  # each (B, M, D, A)


class ToleranceHead(nn.Module):
    """Per (seed, depth): Conv1d C-h1-h2-A -> tolerance (metres, up to 0.05)."""

    def __init__(self, in_channels: int = 256, hidden: Sequence[int] = (128, 128), num_angles: int = NUM_ANGLES):
        super().__init__()
        self.num_angles = int(num_angles)
        self.net = _head(in_channels, hidden, self.num_angles)

    def forward(self, crop_features: torch.Tensor) -> torch.Tensor:
        B, C, M, D = crop_features.shape
        return self.net(crop_features.reshape(B, C, M * D)).view(B, self.num_angles, M, D).permute(0, 2, 3, 1)


def _head(in_channels: int, hidden: Sequence[int], out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    c = in_channels
    for h in hidden:
        layers += [nn.Conv1d(c, h, 1), nn.BatchNorm1d(h), nn.ReLU(inplace=True)]
        c = h
    layers.append(nn.Conv1d(c, out, 1))
    return nn.Sequential(*layers)


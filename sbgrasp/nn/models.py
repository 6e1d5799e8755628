"""Model configurations (presets) and the grasp detection network.

``make_config(variant, preset, **overrides)`` builds a frozen ``ModelConfig``;
``build_model(config)`` returns a ``GraspNetModel`` (variants ``baseline`` / ``full``) or a
``SegNet`` (variant ``seg``). The config is stored in every checkpoint (see ``checkpoint``).

Variants:

- ``baseline``: transformer encoder + robust graspable label, single-radius (0.05 m) cylinder
  crop, no gate, plain loss (``sbl=False``), trained on noisy data (``ncm=False``).
- ``full``: MsCG (4 radii, gated seed feature), SBL-weighted loss, Noisy-clean Mix.
  Ablations are overrides: no MsCG = ``crop_radii_m=(0.05,), seed_gate=False``;
  no SBL = ``sbl=False``; no NcM = ``ncm=False``.
- ``seg``: the OBS instance segmentation network (``segnet.SegNet``).

Presets: ``paper`` (the published sizes, method.md), ``cpu`` (ours, for 2 CPU cores: 10000
points, SA1 1024 centres x 32 samples, 512 seeds, half widths everywhere, 16 points per
cylinder; the seg net's encoder uses 512 / 256 centres; chosen from the measurements of
``benchmarks/bench_models.py``) and ``tiny`` (unit tests only).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import nn

from sbgrasp.grasp import DEPTH_BINS_M, NUM_ANGLES, NUM_VIEWS
from sbgrasp.nn.encoder import make_encoder
from sbgrasp.nn.grouping import CylinderGrouping
from sbgrasp.nn.heads import ApproachHead, OperationHead, ToleranceHead, top_view
from sbgrasp.nn.pointops import pairwise_distance

VARIANTS = ("baseline", "full", "seg")
PRESETS = ("paper", "cpu", "tiny")


@dataclass(frozen=True)
class ModelConfig:
    """Every size and switch of a model; lengths in metres (``_m``), counts are points.

    The data pipeline / detector must feed ``num_points`` points per frame (the model does
    not resample). ``ncm`` is a training-data switch recorded here for the trainer.
    """

    variant: str = "full"
    preset: str = "paper"
    num_points: int = 20000
    # encoder
    sa1_npoint: int = 2048
    sa1_radius_m: float = 0.04
    sa1_nsample: int = 64
    sa1_mlp: tuple = (64, 64, 128)
    num_seeds: int = 1024  # M = SA2 centres
    sa2_radius_m: float = 0.10
    sa2_nsample: int = 32
    sa2_mlp: tuple = (128, 128, 256)
    transformer_k: int = 16
    use_transformer: bool = True
    # approach head
    approach_hidden: int = 256
    num_views: int = NUM_VIEWS
    # cylinder grouping
    crop_radii_m: tuple = (0.02, 0.04, 0.06, 0.08)
    crop_hmin_m: float = -0.02
    crop_hmax_m: tuple = tuple(DEPTH_BINS_M)
    crop_nsample: int = 64
    crop_mlp: tuple = (64, 128, 256)
    seed_gate: bool = True
    # operation / tolerance heads
    operation_hidden: tuple = (128, 128)
    num_angles: int = NUM_ANGLES
    # loss (see losses.grasp_loss)
    sbl: bool = True
    loss_alpha: float = 0.2
    graspable_min_views: int = 10
    graspable_score_thresh: float = 0.1
    operation_score_thresh: float = 0.1
    score_loss: str = "dense"        # "dense" (every angle x depth of a positive seed) | "masked"
    angle_loss: str = "set"          # "set" (any equally good angle) | "argmax" (single label)
    # what the width head predicts: "opening" (the jaw opening the gripper executes, the one
    # width definition of sbgrasp.grasp) or "contact" (legacy checkpoints: contact distance,
    # decoded as 1.2 x prediction)
    width_target: str = "opening"
    # training data
    ncm: bool = True
    # segmentation net (variant "seg")
    seg_fp1_mlp: tuple = (256, 256)
    seg_fp2_mlp: tuple = (128, 128)
    seg_head_hidden: int = 128
    ms_sigma_m: float = 0.02
    ms_iters: int = 10
    ms_merge_radius_m: float = 0.05
    ms_min_points: int = 10
    ms_max_seeds: int = 512

    def to_dict(self) -> dict:
        """Plain dict (tuples kept) for checkpoints / JSON."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        """Inverse of ``to_dict``; lists become tuples; unknown keys raise ``ValueError``."""
        names = {f.name for f in dataclasses.fields(cls)}
        d = dict(d)
        if "width_target" not in d:  # written before the one-opening definition: the old behaviour
            d.update(width_target="contact", score_loss="masked", angle_loss="argmax")
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown ModelConfig fields: {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    def replace(self, **kw) -> "ModelConfig":
        return dataclasses.replace(self, **kw)


_PAPER = ModelConfig()

_CPU = ModelConfig(
    preset="cpu",
    num_points=10000,
    sa1_npoint=1024,
    sa1_nsample=32,
    sa1_mlp=(32, 32, 64),
    num_seeds=512,
    sa2_nsample=32,
    sa2_mlp=(64, 64, 128),
    approach_hidden=128,
    crop_nsample=16,
    crop_mlp=(32, 64, 128),
    operation_hidden=(64, 64),
    seg_fp1_mlp=(128, 128),
    seg_fp2_mlp=(64, 64),
    seg_head_hidden=64,
)

_TINY = ModelConfig(
    preset="tiny",
    num_points=1024,
    sa1_npoint=128,
    sa1_nsample=16,
    sa1_mlp=(16, 16, 32),
    num_seeds=48,
    sa2_nsample=16,
    sa2_mlp=(32, 32, 32),
    transformer_k=8,
    approach_hidden=32,
    crop_nsample=8,
    crop_mlp=(16, 16, 32),
    operation_hidden=(32, 32),
    seg_fp1_mlp=(32, 32),
    seg_fp2_mlp=(32, 32),
    seg_head_hidden=32,
    ms_max_seeds=128,
)

_PRESET_CONFIGS = {"paper": _PAPER, "cpu": _CPU, "tiny": _TINY}

_VARIANT_OVERRIDES = {
    "baseline": dict(crop_radii_m=(0.05,), seed_gate=False, sbl=False, ncm=False),
    "full": dict(crop_radii_m=(0.02, 0.04, 0.06, 0.08), seed_gate=True, sbl=True, ncm=True),
    "seg": dict(crop_radii_m=(0.05,), seed_gate=False, sbl=False, ncm=False),
}


# the cpu segmentation net runs its encoder on fewer centres (it only has to find objects)
_PRESET_VARIANT_OVERRIDES = {
    ("seg", "cpu"): dict(sa1_npoint=512, num_seeds=256),
}


def make_config(variant: str = "full", preset: str = "cpu", **overrides) -> ModelConfig:
    """The config of ``variant`` (baseline / full / seg) at ``preset`` (paper / cpu / tiny), plus overrides."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {VARIANTS}")
    if preset not in _PRESET_CONFIGS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {PRESETS}")
    cfg = _PRESET_CONFIGS[preset].replace(variant=variant, **_VARIANT_OVERRIDES[variant],
                                          **_PRESET_VARIANT_OVERRIDES.get((variant, preset), {}))
    return cfg.replace(**overrides) if overrides else cfg


def build_model(config: ModelConfig) -> nn.Module:
    """``GraspNetModel`` for baseline / full, ``SegNet`` for seg."""
    if config.variant == "seg":
        from sbgrasp.nn.segnet import SegNet

        return SegNet(config)
    return GraspNetModel(config)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def set_bn_momentum(model: nn.Module, momentum: float) -> None:
    """Set the momentum of every BatchNorm layer (the trainer's 0.5 * 0.5^(epoch // 2), floor 0.001)."""
    for m in model.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.momentum = momentum


def fuse_for_inference(model: nn.Module) -> nn.Module:
    """An eval-mode deep copy with every Conv -> BatchNorm pair (inside ``nn.Sequential``) folded
    into one Conv. Same outputs up to float rounding, fewer passes over the large grouping
    tensors; for inference only (its state dict differs: save the unfused model)."""
    import copy

    from torch.nn.utils.fusion import fuse_conv_bn_eval

    fused = copy.deepcopy(model).eval()
    for mod in fused.modules():
        if not isinstance(mod, nn.Sequential):
            continue
        names = list(mod._modules.keys())
        for a, b in zip(names[:-1], names[1:]):
            conv, bn = mod._modules[a], mod._modules[b]
            if isinstance(conv, (nn.Conv1d, nn.Conv2d)) and isinstance(bn, (nn.BatchNorm1d, nn.BatchNorm2d)):
                mod._modules[a] = fuse_conv_bn_eval(conv, bn)
                mod._modules[b] = nn.Identity()
    return fused


class GraspNetModel(nn.Module):
    """Encoder -> approach head -> cylinder grouping (crop or MsCG) -> operation + tolerance heads.

    ``forward(points, grasp_points=None, grasp_points_valid=None, graspable_only=False)``:

    - ``points (B, N, 3)`` float32, camera frame, metres.
    - ``grasp_points (B, P, 3)`` (training only): labelled grasp points; each seed is matched
      to its nearest valid one, the crop is taken there (GraspNet-baseline stage 2), and the
      match goes to the loss. ``grasp_points_valid (B, P)`` bool marks padding (False).
    - ``graspable_only`` (inference): crop only seeds predicted graspable (see ``predict``).

    Returns a dict (M = seeds, V = 300 views, D = 4 depths, A = 12 angles, C = seed channels):

    - ``seed_xyz (B, M, 3)``: seed positions; ``seed_inds (B, M)`` int64 into ``points``
    - ``seed_features (B, C, M)``
    - ``graspable_logits (B, M, 2)``: class 1 = graspable
    - ``view_scores (B, M, V)``: predicted view score; ``top_view_inds (B, M)`` its argmax
    - ``top_view_rot (B, M, 3, 3)``: gripper rotation of the top view (approach = -view, angle 0)
    - ``crop_xyz (B, M, 3)``: where the cylinders were cropped = the grasp points
      (``seed_xyz`` at inference, the matched ground-truth grasp point in training)
    - ``grasp_score (B, M, D, A)``: predicted score label (ln(u_max/mu) scale)
    - ``grasp_angle_logits (B, M, D, A)``: in-plane angle class logits (angle k*pi/12)
    - ``grasp_width (B, M, D, A)``: predicted width in metres (before the 1.2x decode factor)
    - ``grasp_tolerance (B, M, D, A)``: predicted tolerance in metres (0..0.05)
    - training only: ``seed_grasp_inds (B, M)`` int64 into ``grasp_points`` and
      ``seed_grasp_valid (B, M)`` bool (False when the frame has no valid grasp point).
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        if config.variant == "seg":
            raise ValueError("GraspNetModel takes variant baseline or full; use build_model for seg")
        self.config = config
        self.encoder = make_encoder(config)
        C = self.encoder.out_channels
        self.approach = ApproachHead(C, config.approach_hidden, config.num_views)
        self.grouping = CylinderGrouping(config.crop_radii_m, config.crop_hmin_m, config.crop_hmax_m,
                                         config.crop_nsample, config.crop_mlp, C, config.seed_gate)
        Cc = self.grouping.out_channels
        self.operation = OperationHead(Cc, config.operation_hidden, config.num_angles)
        self.tolerance = ToleranceHead(Cc, config.operation_hidden, config.num_angles)

    def encode(self, points: torch.Tensor) -> dict[str, torch.Tensor]:
        """Encoder only: ``seed_xyz``, ``seed_features``, ``seed_inds`` (+ SA1 intermediates)."""
        return self.encoder(points)

    def predict(self, points: torch.Tensor, seed_xyz: torch.Tensor, seed_features: torch.Tensor,
                crop_xyz: torch.Tensor | None = None, graspable_only: bool = False,
                min_seeds: int = 0, view_weights: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Heads at given seed positions / features (used by OBS / FS with interpolated features).

        ``view_weights (B, V)`` (inference): the top view of a seed is the argmax of its view
        scores times these weights (a deployment preference, e.g. upright hands); ``view_scores``
        stay the network's.

        ``graspable_only`` (inference, eval mode): crop and run the operation / tolerance heads
        only for the seeds decoding keeps (graspable argmax 1, topped up to ``min_seeds`` by
        graspable probability); the outputs of the other seeds are 0. Exact for decoding with
        the same ``graspable_only`` / ``min_seeds``, and much cheaper.
        """
        graspable, views = self.approach(seed_features)
        ranked = views.detach() if view_weights is None else views.detach() * view_weights.to(views).unsqueeze(1)
        inds, rot = top_view(ranked, self.approach.views)
        centers = seed_xyz if crop_xyz is None else crop_xyz
        if graspable_only:
            if self.training:
                raise ValueError("graspable_only is for inference (eval mode): BN statistics would change")
            from sbgrasp.nn.decode import _kept_seeds

            prob1 = torch.softmax(graspable.float(), dim=-1)[..., 1]
            keep = torch.stack([_kept_seeds(prob1[b], True, min_seeds) for b in range(prob1.shape[0])])
            score, angle, width, tol = self._heads_graspable_only(points, centers, rot, seed_features, keep)
        else:
            crop = self.grouping(points, centers, rot, seed_features)
            score, angle, width = self.operation(crop)
            tol = self.tolerance(crop)
        return {
            "seed_xyz": seed_xyz, "seed_features": seed_features,
            "graspable_logits": graspable, "view_scores": views,
            "top_view_inds": inds, "top_view_rot": rot, "crop_xyz": centers,
            "grasp_score": score, "grasp_angle_logits": angle, "grasp_width": width, "grasp_tolerance": tol,
        }

    def _heads_graspable_only(self, points, centers, rot, seed_features, keep):
        B, M = keep.shape
        D, A = len(self.config.crop_hmax_m), self.config.num_angles
        outs = [points.new_zeros(B, M, D, A) for _ in range(4)]
        n = keep.sum(-1)
        K = int(n.max().item()) if B else 0
        if K == 0:
            return outs
        # pack the kept seeds of each frame first (stable), pad with repeats of a kept seed
        order = torch.argsort((~keep).to(torch.int8), dim=-1, stable=True)[:, :K]  # (B, K)
        valid = torch.arange(K, device=keep.device) < n.unsqueeze(-1)
        order = torch.where(valid, order, order[:, :1])
        c = torch.gather(centers, 1, order.unsqueeze(-1).expand(B, K, 3))
        r = torch.gather(rot, 1, order.view(B, K, 1, 1).expand(B, K, 3, 3))
        f = torch.gather(seed_features, 2, order.unsqueeze(1).expand(-1, seed_features.shape[1], -1))
        crop = self.grouping(points, c, r, f)
        res = [*self.operation(crop), self.tolerance(crop)]
        for o, x in zip(outs, res):
            for b in range(B):
                nb = int(n[b])
                if nb:
                    o[b, order[b, :nb]] = x[b, :nb]
        return outs

    def forward(self, points: torch.Tensor, grasp_points: torch.Tensor | None = None,
                grasp_points_valid: torch.Tensor | None = None, graspable_only: bool = False,
                min_seeds: int = 0) -> dict[str, torch.Tensor]:
        enc = self.encode(points)
        seed_xyz = enc["seed_xyz"]
        extra: dict[str, torch.Tensor] = {}
        crop_xyz = None
        if grasp_points is not None:
            gi, gvalid, crop_xyz = match_grasp_points(seed_xyz, grasp_points, grasp_points_valid)
            extra = {"seed_grasp_inds": gi, "seed_grasp_valid": gvalid}
        out = self.predict(points, seed_xyz, enc["seed_features"], crop_xyz, graspable_only=graspable_only,
                           min_seeds=min_seeds)
        out["seed_inds"] = enc["seed_inds"]
        out.update(extra)
        return out


@torch.no_grad()
def match_grasp_points(seed_xyz: torch.Tensor, grasp_points: torch.Tensor,
                       grasp_points_valid: torch.Tensor | None = None):
    """Nearest valid grasp point of each seed: ``inds (B, M)``, ``valid (B, M)``, ``xyz (B, M, 3)``.

    Where a frame has no valid grasp point, ``valid`` is False and ``xyz`` is the seed itself.
    """
    gp = grasp_points.to(seed_xyz.dtype)
    B, M = seed_xyz.shape[:2]
    if grasp_points_valid is None:
        grasp_points_valid = torch.ones(gp.shape[:2], dtype=torch.bool, device=gp.device)
    gvalid = grasp_points_valid.bool()
    idx = torch.zeros(B, M, dtype=torch.long, device=seed_xyz.device)
    step = max(1, (1 << 22) // max(1, gp.shape[1]))
    for b in range(B):
        if not bool(gvalid[b].any()):
            continue
        vi = torch.nonzero(gvalid[b]).squeeze(-1)
        for s0 in range(0, M, step):
            d = pairwise_distance(seed_xyz[b:b + 1, s0:s0 + step], gp[b:b + 1, vi])[0]
            idx[b, s0:s0 + step] = vi[d.argmin(-1)]
    valid = gvalid.any(-1, keepdim=True).expand(B, M)
    xyz = torch.gather(gp, 1, idx.unsqueeze(-1).expand(-1, -1, 3))
    xyz = torch.where(valid.unsqueeze(-1), xyz, seed_xyz)
    return idx, valid, xyz

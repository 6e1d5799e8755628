"""Checkpoints: weights plus everything needed to rebuild and audit the model.

A checkpoint is a ``torch.save``'d dict of plain types and tensors only, so it loads with
``torch.load(..., weights_only=True)`` (no arbitrary unpickling; a downloaded file cannot
run code)::

    format            "sbgrasp-checkpoint"
    format_version    1
    sbgrasp_version   package version that wrote it
    variant, preset   copied from the config for quick checks
    config            ModelConfig.to_dict()
    dataset_manifest_hash   str ("" if none)
    state_dict        the model's tensors
    extra             dict of plain values (training config, losses, epoch, ...)
    optimizer / scheduler   optional state dicts (for resuming)

``load_checkpoint`` raises ``CheckpointError`` (a ``ValueError``) for an unreadable or
corrupt file, a file that is not an sbgrasp checkpoint, a variant / preset other than the
one asked for, or weights that do not fit the config (missing / unexpected / mis-shaped).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import torch

from sbgrasp.nn.models import ModelConfig, build_model

FORMAT = "sbgrasp-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint cannot be used: unreadable, corrupt, or not matching what was asked for."""


def _version() -> str:
    try:
        from sbgrasp import __version__

        return str(__version__)
    except Exception:  # pragma: no cover
        return "unknown"


def _plain(x):
    """Recursively turn numpy values into plain Python so the file stays ``weights_only``-loadable."""
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(_plain(v) for v in x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    return x


def save_checkpoint(path, model: torch.nn.Module, *, dataset_manifest_hash: str = "", extra: dict | None = None,
                    optimizer_state: dict | None = None, scheduler_state: dict | None = None) -> Path:
    """Write ``model`` (which must carry ``.config``, a ``ModelConfig``) atomically to ``path``."""
    cfg = getattr(model, "config", None)
    if not isinstance(cfg, ModelConfig):
        raise TypeError("save_checkpoint needs a model with a ModelConfig in .config")
    ckpt = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "sbgrasp_version": _version(),
        "variant": cfg.variant,
        "preset": cfg.preset,
        "config": cfg.to_dict(),
        "dataset_manifest_hash": str(dataset_manifest_hash or ""),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "extra": _plain(dict(extra or {})),
    }
    if optimizer_state is not None:
        ckpt["optimizer"] = optimizer_state
    if scheduler_state is not None:
        ckpt["scheduler"] = scheduler_state
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        torch.save(ckpt, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def read_checkpoint(path, map_location="cpu") -> dict:
    """The raw checkpoint dict, validated for format (weights_only load)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # corrupt zip, truncated file, forbidden pickle globals, ...
        raise CheckpointError(f"cannot read checkpoint {path}: {type(exc).__name__}: {exc}") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an sbgrasp checkpoint (no format={FORMAT!r} entry)")
    if int(ckpt.get("format_version", -1)) > FORMAT_VERSION:
        raise CheckpointError(f"{path} has format version {ckpt.get('format_version')}; this sbgrasp reads "
                              f"up to {FORMAT_VERSION}")
    for key in ("config", "state_dict"):
        if not isinstance(ckpt.get(key), dict):
            raise CheckpointError(f"{path} lacks its {key!r} entry")
    return ckpt


def load_checkpoint(path, *, variant: str | None = None, preset: str | None = None, map_location="cpu",
                    eval_mode: bool = True):
    """Rebuild the model from ``path``: returns ``(model, meta)``.

    ``meta`` is the checkpoint dict without ``state_dict`` (config, preset, manifest hash,
    version, extra, optimizer / scheduler states if saved). ``variant`` / ``preset``, when
    given, must match the checkpoint's.
    """
    ckpt = read_checkpoint(path, map_location)
    try:
        cfg = ModelConfig.from_dict(ckpt["config"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: bad model config: {exc}") from exc
    if variant is not None and cfg.variant != variant:
        raise CheckpointError(f"{path} holds a {cfg.variant!r} model, expected {variant!r}")
    if preset is not None and cfg.preset != preset:
        raise CheckpointError(f"{path} was built with preset {cfg.preset!r}, expected {preset!r}")
    try:
        model = build_model(cfg)
    except Exception as exc:
        raise CheckpointError(f"{path}: cannot build a model from its config: {exc}") from exc
    sd = ckpt["state_dict"]
    own = model.state_dict()
    missing = sorted(set(own) - set(sd))
    unexpected = sorted(set(sd) - set(own))
    if missing or unexpected:
        raise CheckpointError(f"{path}: weights do not fit a {cfg.variant!r}/{cfg.preset!r} model: "
                              f"missing {missing[:5]}{'...' if len(missing) > 5 else ''}, "
                              f"unexpected {unexpected[:5]}{'...' if len(unexpected) > 5 else ''}")
    bad = [k for k in own if tuple(own[k].shape) != tuple(sd[k].shape)]
    if bad:
        raise CheckpointError(f"{path}: mis-shaped weights {bad[:5]} for a {cfg.variant!r}/{cfg.preset!r} model")
    model.load_state_dict(sd, strict=True)
    if eval_mode:
        model.eval()
    meta = {k: v for k, v in ckpt.items() if k != "state_dict"}
    return model, meta

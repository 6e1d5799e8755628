"""Copy a trained model into the package as shipped weights (``sbgrasp/weights/``).

``python -m sbgrasp.training.export SOURCE NAME`` writes ``sbgrasp/weights/NAME_cpu.pt``
(re-saved without optimizer state) and ``NAME_cpu.json`` (training config, preset, dataset
manifest hash and manifest config, epochs, losses of the first and last epochs, wall time).
SOURCE is a finished run's folder (its ``final.pt`` and ``final.json``) or a checkpoint file
(``final.pt``, ``epoch_NNN.pt`` or a committed copy): the summary is then rebuilt from the
checkpoint's own record. A model fine-tuned from other weights (``--init``) keeps the summary
of those weights under ``"init_from"`` (read from the ``.json`` beside them when it exists,
else from the checkpoint), so the shipped file says every stage it went through even after
the weights it started from are replaced.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
REPO_ROOT = WEIGHTS_DIR.parent.parent
_HEAVY_KEYS = ("dataset_manifest",)  # the earlier stage's full dataset manifest; its hash stays in the record


def _portable(obj):
    """``obj`` with every absolute path string inside the repository made relative to its root,
    so that a shipped record names ``runs/large``, not the folder of the machine that trained it."""
    if isinstance(obj, dict):
        return {k: _portable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_portable(v) for v in obj]
    if isinstance(obj, str) and obj.startswith("/"):
        try:
            return str(Path(obj).relative_to(REPO_ROOT))
        except ValueError:
            return obj
    return obj


def _init_record(init) -> dict | None:
    """The summary of the weights a run started from (``--init``), with their own lineage."""
    from sbgrasp.nn.checkpoint import load_checkpoint
    from sbgrasp.training.trainer import run_summary

    if not init:
        return None
    path = Path(init)
    if not path.is_absolute() and not path.is_file():
        candidate = REPO_ROOT / path  # relative to the repository root
        path = candidate if candidate.is_file() else path
    sidecar = path.with_suffix(".json")
    if sidecar.is_file():
        rec = json.loads(sidecar.read_text())
    elif path.is_file():
        model, meta = load_checkpoint(path)
        rec = run_summary(model.config.to_dict(), meta.get("dataset_manifest_hash", ""), meta.get("extra", {}))
        rec["init_from"] = _init_record(rec["train"].get("init"))
    else:
        return {"file": str(init), "missing": True}
    rec = {k: v for k, v in rec.items() if k not in _HEAVY_KEYS}
    rec["file"] = str(init)
    return rec


def export(source, name: str, weights_dir=WEIGHTS_DIR) -> Path:
    from sbgrasp.nn.checkpoint import load_checkpoint, save_checkpoint
    from sbgrasp.training.trainer import run_summary

    source = Path(source)
    weights_dir = Path(weights_dir)
    if source.is_dir():
        model, meta = load_checkpoint(source / "final.pt")
        summary = json.loads((source / "final.json").read_text())
    elif source.is_file():
        model, meta = load_checkpoint(source)
        summary = run_summary(model.config.to_dict(), meta.get("dataset_manifest_hash", ""), meta.get("extra", {}))
    else:
        raise FileNotFoundError(f"{source}: neither a training run folder nor a checkpoint file")
    data = Path(summary.get("dataset", ""))
    man = data / "manifest.json"
    if man.is_file():
        m = json.loads(man.read_text())
        summary["dataset_manifest"] = {"config_hash": m.get("config_hash"), "config": m.get("config"),
                                       "scenes_done": m.get("scenes_done"), "timing_s": m.get("timing_s")}
    init = summary.get("train", {}).get("init")
    if init:  # read before the weights it names may be overwritten below
        summary["init_from"] = _init_record(init)
    weights_dir.mkdir(parents=True, exist_ok=True)
    out = weights_dir / f"{name}_{model.config.preset}.pt"
    save_checkpoint(out, model, dataset_manifest_hash=meta.get("dataset_manifest_hash", ""),
                    extra={k: v for k, v in meta.get("extra", {}).items() if k != "history"}
                    | {"history": meta.get("extra", {}).get("history", [])})
    out.chmod(0o644)  # the atomic writer's temp file is private; shipped weights must be readable
    summary["file"] = out.name
    summary["file_bytes"] = out.stat().st_size
    (weights_dir / f"{name}_{model.config.preset}.json").write_text(json.dumps(_portable(summary), indent=1,
                                                                               default=str))
    return out


if __name__ == "__main__":
    p = export(sys.argv[1], sys.argv[2])
    print(f"exported {p} ({p.stat().st_size / 1e6:.2f} MB)")

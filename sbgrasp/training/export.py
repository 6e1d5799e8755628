"""Copy a finished run's ``final.pt`` into the package as shipped weights (``sbgrasp/weights/``).

``python -m sbgrasp.training.export RUN_DIR NAME`` writes ``sbgrasp/weights/NAME_cpu.pt``
(re-saved without optimizer state) and ``NAME_cpu.json`` (training config, preset, dataset
manifest hash and manifest config, epochs, losses of the first and last epochs, wall time).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"


def export(run_dir, name: str, weights_dir=WEIGHTS_DIR) -> Path:
    from sbgrasp.nn.checkpoint import load_checkpoint, save_checkpoint

    run_dir = Path(run_dir)
    model, meta = load_checkpoint(run_dir / "final.pt")
    summary = json.loads((run_dir / "final.json").read_text())
    data = Path(summary.get("dataset", ""))
    man = data / "manifest.json"
    if man.is_file():
        m = json.loads(man.read_text())
        summary["dataset_manifest"] = {"config_hash": m.get("config_hash"), "config": m.get("config"),
                                       "scenes_done": m.get("scenes_done"), "timing_s": m.get("timing_s")}
    weights_dir = Path(weights_dir)
    weights_dir.mkdir(parents=True, exist_ok=True)
    out = weights_dir / f"{name}_{model.config.preset}.pt"
    save_checkpoint(out, model, dataset_manifest_hash=meta.get("dataset_manifest_hash", ""),
                    extra={k: v for k, v in meta.get("extra", {}).items() if k != "history"}
                    | {"history": meta.get("extra", {}).get("history", [])})
    out.chmod(0o644)  # the atomic writer's temp file is private; shipped weights must be readable
    summary["file"] = out.name
    summary["file_bytes"] = out.stat().st_size
    (weights_dir / f"{name}_{model.config.preset}.json").write_text(json.dumps(summary, indent=1, default=str))
    return out


if __name__ == "__main__":
    p = export(sys.argv[1], sys.argv[2])
    print(f"exported {p} ({p.stat().st_size / 1e6:.2f} MB)")

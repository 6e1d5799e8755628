#!/usr/bin/env python3
"""Validation curve: AP and AP_S of every epoch checkpoint of a training run on held-out frames.

    python scripts/val_curve.py RUN_DIR --variant baseline|full [--data VAL_DATA] [--out OUT]

RUN_DIR holds ``epoch_NNN.pt`` (``sbgrasp train --keep-epochs``). The validation frames are
their own dataset, never used for training nor for the reported test tables: the ``default``
preset with another seed (2031) and only ``test_seen`` scenes (4 scenes x 4 views = 16 frames
of the seen objects in new piles), generated into ``--data`` on first use (resumable). Each
epoch's grasps go to ``OUT/epoch_NNN/`` (resumable), and ``OUT/curve.json`` / ``OUT/curve.md``
list AP, AP_S, AP_M, AP_L per epoch; the best epoch by the mean of AP and AP_S decides where
to stop.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path


def validation_config():
    from sbgrasp.data.presets import preset

    return preset("default").replace(name="default-val", seed=2031,
                                     scenes={"train": 0, "test_seen": 4, "test_similar": 0, "test_novel": 0})


def main(argv=None) -> int:
    from sbgrasp.data.generate import generate_dataset
    from sbgrasp.evaluation.ap import APConfig, ScaleAPConfig, evaluate
    from sbgrasp.evaluation.predict import load_for_evaluation, predict_dataset

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("--variant", required=True, choices=("baseline", "full", "full+obs"))
    ap.add_argument("--data", default="runs/default_val")
    ap.add_argument("--out", default=None, help="default RUN_DIR/val")
    a = ap.parse_args(argv)
    run = Path(a.run_dir)
    out = Path(a.out) if a.out else run / "val"
    generate_dataset(validation_config(), a.data, workers=1, progress=False, log=lambda m: None)
    ckpts = sorted(run.glob("epoch_*.pt"), key=lambda p: int(re.findall(r"\d+", p.stem)[0]))
    if not ckpts:
        raise SystemExit(f"{run}: no epoch_NNN.pt (train with --keep-epochs)")
    rows = []
    for ck in ckpts:
        e = int(re.findall(r"\d+", ck.stem)[0])
        gdir = out / f"epoch_{e:03d}"
        predict_dataset(load_for_evaluation(f"{a.variant}@{ck}"), a.data, gdir, splits=("seen",))
        rep = evaluate(gdir, a.data, split="seen", config=APConfig(), scale_config=ScaleAPConfig())
        ov = rep["overall"]
        row = {"epoch": e, "AP": ov["standard"]["AP"], **{k: ov["scale"][k] for k in ("AP_S", "AP_M", "AP_L")},
               "frames": len(rep["per_frame"])}
        rows.append(row)
        print(json.dumps(row), flush=True)
    best = max(rows, key=lambda r: (r["AP"] + r["AP_S"]) / 2)
    (out / "curve.json").write_text(json.dumps({"run": str(run), "variant": a.variant, "data": a.data,
                                                "rows": rows, "best_epoch": best["epoch"]}, indent=1))
    lines = [f"# Validation curve: {run} ({a.variant}, {rows[0]['frames']} held-out frames of {a.data})", "",
             "| epoch | AP | AP_S | AP_M | AP_L |", "|---|---|---|---|---|"]
    lines += [f"| {r['epoch']} | {r['AP']:.1f} | {r['AP_S']:.1f} | {r['AP_M']:.1f} | {r['AP_L']:.1f} |" for r in rows]
    lines += ["", f"Best epoch by (AP + AP_S) / 2: {best['epoch']}"]
    (out / "curve.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

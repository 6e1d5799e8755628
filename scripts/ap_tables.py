#!/usr/bin/env python3
"""Table 1 / Table 2 analogues: AP of several detectors on a dataset's test splits.

    python scripts/ap_tables.py OUT --data DATA --model LABEL=SPEC [--model LABEL=SPEC ...]
                                [--note LABEL=TEXT ...] [--pair A,B ...] [--threads N]

SPEC is anything ``sbgrasp eval-ap --detector`` takes (``baseline``, ``full+obs``,
``full@runs/train/full_noSBL/final.pt``, ...). For each model: ``OUT/LABEL/grasps/`` (the
grasp files, resumable) and ``OUT/LABEL/report.json`` (the ``eval-ap`` report; a model whose
report exists is not run again). Then ``OUT/tables.md``: Table 1 (AP_S / AP_M / AP_L and their
mean per split: top 20, 5 per object) and Table 2 (AP, AP_0.8, AP_0.4 per split: top 50, 10 per
object), plus ``OUT/tables.json`` with the same numbers and seconds per frame. ``--pair A,B``
adds B - A for AP / AP_S / AP_M / AP_L over the test piles (per-pile means), with a two-sided
pile-swap permutation p-value (the test of the results tables and the regression check), and the
ratio of mean AP_S (B / A) with the interval of the inverted test.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

SPLITS = ("seen", "similar", "novel")


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.1f}"


def run_model(label: str, spec: str, data: str, out: Path) -> dict:
    from sbgrasp.evaluation.ap import save_report
    from sbgrasp.evaluation.predict import predict_and_evaluate

    d = out / label
    rpath = d / "report.json"
    if rpath.is_file():
        rep = json.loads(rpath.read_text())
        if rep.get("data_dir") != str(data) or rep.get("detector") != spec:
            raise SystemExit(f"{rpath} holds {rep.get('detector')!r} on {rep.get('data_dir')}, not {spec!r} on "
                             f"{data}: use another OUT or another label")
        return rep
    t0 = time.perf_counter()
    rep = predict_and_evaluate(spec, data, d / "grasps", progress=True)
    rep["detector"] = spec
    rep["wall_s"] = time.perf_counter() - t0
    d.mkdir(parents=True, exist_ok=True)
    save_report(rep, rpath)
    return rep


def tables(rows: list[tuple[str, dict]], notes: dict[str, str]) -> str:
    lines = ["## Table 1 analogue: AP_S / AP_M / AP_L (top 20, 5 per object) per test split", ""]
    head = "| model |" + "".join(f" {s} S | {s} M | {s} L | {s} mean |" for s in SPLITS) + " note |"
    lines += [head, "|" + "---|" * (2 + 4 * len(SPLITS))]
    for label, rep in rows:
        cells = []
        for s in SPLITS:
            sc = rep["splits"].get(s, {}).get("scale", {})
            cells += [_fmt(sc.get("AP_S")), _fmt(sc.get("AP_M")), _fmt(sc.get("AP_L")), _fmt(sc.get("mean"))]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {notes.get(label, '')} |")
    lines += ["", "## Table 2 analogue: AP / AP_0.8 / AP_0.4 (top 50, 10 per object) per test split", ""]
    head = "| model |" + "".join(f" {s} AP | {s} AP0.8 | {s} AP0.4 |" for s in SPLITS) + " s/frame |"
    lines += [head, "|" + "---|" * (2 + 3 * len(SPLITS))]
    for label, rep in rows:
        cells = []
        for s in SPLITS:
            st = rep["splits"].get(s, {}).get("standard", {})
            cells += [_fmt(st.get("AP")), _fmt(st.get("AP_0.8")), _fmt(st.get("AP_0.4"))]
        spf = rep.get("predict", {}).get("seconds_per_frame")
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {'n/a' if spf is None else f'{spf:.2f}'} |")
    frames = {s: rows[0][1]["splits"].get(s, {}).get("standard", {}).get("frames") for s in SPLITS} if rows else {}
    lines += ["", "Test frames per split: " + ", ".join(f"{s} {n}" for s, n in frames.items()) + "."]
    return "\n".join(lines) + "\n"


def pair_rows(reports: dict, pairs: list[str]) -> list[str]:
    """B - A over the test piles (the mean of each pile's views: views of one pile are not
    independent), two-sided pile-swap permutation p, and the ratio of mean AP_S with the interval
    that inverts the same test (as the results tables: :mod:`sbgrasp.experiments.render`)."""
    import numpy as np

    from sbgrasp.experiments.render import ap_piles, ratio_interval
    from sbgrasp.trials.stats import paired_permutation_test

    lines = ["", "## Paired differences (test piles, B - A; two-sided pile-swap permutation p)", "",
             "AP_S B / A: the ratio of mean AP_S, with the 95 % interval of the inverted pile-swap test", "",
             "| B vs A | piles | AP | AP_S | AP_M | AP_L | AP_S B / A [95 % CI] |", "|---|---|---|---|---|---|---|"]
    for pair in pairs:
        a, b = pair.split(",")
        if reports[a].get("data_dir") != reports[b].get("data_dir"):
            raise SystemExit(f"--pair {pair}: the two reports were scored on different datasets "
                             f"({reports[a].get('data_dir')} vs {reports[b].get('data_dir')})")
        pa, pb = ap_piles(reports[a]), ap_piles(reports[b])
        keys = sorted(set(pa) & set(pb))
        cells = [str(len(keys))]
        for fig in ("AP", "AP_S", "AP_M", "AP_L"):
            va = np.array([pa[k][fig] for k in keys])
            vb = np.array([pb[k][fig] for k in keys])
            r = paired_permutation_test(va, np.ones_like(va), vb, np.ones_like(vb), interval=False)
            cells.append(f"{r.diff:+.1f} (p {r.p:.3f})")
        va = np.array([pa[k]["AP_S"] for k in keys])
        vb = np.array([pb[k]["AP_S"] for k in keys])
        lo, hi = ratio_interval(va, vb)
        cells.append(f"{vb.mean() / va.mean():.2f} [{lo:.2f}, {hi:.2f}]" if va.mean() > 0 else "n/a")
        lines.append(f"| {b} vs {a} | " + " | ".join(cells) + " |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", action="append", required=True, help="LABEL=SPEC")
    ap.add_argument("--note", action="append", default=[], help="LABEL=TEXT (e.g. the training schedule)")
    ap.add_argument("--pair", action="append", default=[], help="A,B: paired difference B - A")
    ap.add_argument("--threads", type=int, default=None)
    a = ap.parse_args(argv)
    if a.threads:
        import torch

        torch.set_num_threads(a.threads)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    models = []
    for m in a.model:
        if "=" not in m:
            ap.error(f"--model wants LABEL=SPEC, got {m!r}")
        models.append(tuple(m.split("=", 1)))
    notes = dict(n.split("=", 1) for n in a.note)
    rows = []
    for label, spec in models:
        rep = run_model(label, spec, a.data, out)
        rows.append((label, rep))
        print(f"{label}: done ({rep.get('wall_s', 0):.0f} s)", file=sys.stderr)
    text = tables(rows, notes)
    if a.pair:
        text += "\n".join(pair_rows(dict(rows), a.pair)) + "\n"
    (out / "tables.md").write_text(text)
    (out / "tables.json").write_text(json.dumps({
        label: {"detector": rep.get("detector"), "splits": rep["splits"], "overall": rep["overall"],
                "seconds_per_frame": rep.get("predict", {}).get("seconds_per_frame"), "note": notes.get(label, "")}
        for label, rep in rows}, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

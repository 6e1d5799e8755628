#!/usr/bin/env python3
"""Where the clutter gain of the full model went: full (and full+obs) minus baseline, pooled SR and
SCR, on every clutter protocol with runs of all three, and whether the protocols' gains differ.

For each protocol: B - A with the paired scene-swap permutation test (as in the tables). Between
two protocols X and Y: the difference of their gains, tested by permuting the protocol labels of
the scenes (each scene keeps its own paired A and B; under H0 both protocols draw scenes from one
population of paired outcomes), two-sided, Monte Carlo. A dev protocol on which the weights and
stopping rules were chosen is expected to show a larger gain than fresh scenes (selection), and
chance alone spreads 20-40-scene gains by about 10 points.

Run: python scripts/clutter_gain.py [--out docs/results/analysis/clutter_gain.md]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: protocol -> (folder, split, run-id suffix): every set with the detector settings the dev runs had
#: (the can steps off; the test runs of that state are table3_test's ``*_csoff``)
SETS = {
    "clutter_30": ("docs/results/table3_dev", "dev: weights, stopping rule and settings chosen on it", ""),
    "clutter_20": ("docs/results/table3_dev", "dev: read while weights and settings were judged", ""),
    "clutter_test": ("docs/results/table3_test", "test: sealed, fresh seed", "_csoff"),
}


def _scenes(folder: Path, protocol: str, det: str) -> dict:
    from sbgrasp.trials.results import load_run
    from sbgrasp.trials.summary import trial_units

    run = load_run(folder / f"{protocol}_{det}{SETS[protocol][2]}", warn=False)
    return {u["trial"]: u for u in trial_units(run)}


def _paired(protocol: str, a: str, b: str):
    folder = ROOT / SETS[protocol][0]
    ua, ub = _scenes(folder, protocol, a), _scenes(folder, protocol, b)
    keys = sorted(set(ua) & set(ub))
    rows = np.array([[ua[k]["successes"], ua[k]["attempts"], ub[k]["successes"], ub[k]["attempts"],
                      ua[k]["objects_removed"], ua[k]["objects_placed"], ub[k]["objects_removed"],
                      ub[k]["objects_placed"]] for k in keys], dtype=float)
    return rows


def _gain(rows: np.ndarray, fig: str) -> float:
    i = 0 if fig == "SR" else 4
    return rows[:, i + 2].sum() / rows[:, i + 3].sum() - rows[:, i].sum() / rows[:, i + 1].sum()


def _between(x: np.ndarray, y: np.ndarray, fig: str, n: int = 20000, seed: int = 0) -> float:
    obs = _gain(x, fig) - _gain(y, fig)
    both = np.vstack([x, y])
    rng = np.random.default_rng(seed)
    hits = 1
    for _ in range(n - 1):
        idx = rng.permutation(len(both))
        d = _gain(both[idx[: len(x)]], fig) - _gain(both[idx[len(x):]], fig)
        hits += abs(d) >= abs(obs) - 1e-12
    return hits / n


def main(argv=None) -> int:
    from sbgrasp.trials.stats import paired_permutation_test

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None, help="also write the Markdown here")
    args = ap.parse_args(argv)
    lines = ["# The clutter gain across protocols", "",
             "Rendered by `python scripts/clutter_gain.py --out docs/results/analysis/clutter_gain.md` from the "
             "committed runs of the dev and test tables, all with the learned detectors' can steps off "
             "(the test rows: table3_test's `_csoff` runs), the settings the dev runs had.", "",
             "| B vs A | protocol | split | scenes | SR: B - A [95 % CI], p | SCR: B - A [95 % CI], p |",
             "|---|---|---|---|---|---|"]
    data = {}
    for b in ("full", "full+obs"):
        for proto, (_, split, _suffix) in SETS.items():
            rows = _paired(proto, "baseline", b)
            data[(b, proto)] = rows
            cells = []
            for i in (0, 4):
                r = paired_permutation_test(rows[:, i], rows[:, i + 1], rows[:, i + 2], rows[:, i + 3])
                cells.append(f"{100 * r.diff:+.1f} [{100 * r.ci[0]:+.1f}, {100 * r.ci[1]:+.1f}], p {r.p:.3f}")
            lines.append(f"| {b} vs baseline | {proto} | {split} | {len(rows)} | {cells[0]} | {cells[1]} |")
    lines += ["", "Do two protocols' gains differ? (scene labels permuted between them, two-sided, 20,000 "
              "Monte Carlo permutations):", "", "| B vs baseline | X vs Y | SR: gain X - gain Y, p | "
              "SCR: gain X - gain Y, p |", "|---|---|---|---|"]
    for b in ("full", "full+obs"):
        for x, y in (("clutter_30", "clutter_test"), ("clutter_20", "clutter_test"), ("clutter_30", "clutter_20")):
            cells = []
            for fig in ("SR", "SCR"):
                gx, gy = _gain(data[(b, x)], fig), _gain(data[(b, y)], fig)
                cells.append(f"{100 * (gx - gy):+.1f}, p {_between(data[(b, x)], data[(b, y)], fig):.3f}")
            lines.append(f"| {b} | {x} vs {y} | {cells[0]} | {cells[1]} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

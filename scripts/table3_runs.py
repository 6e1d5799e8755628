#!/usr/bin/env python3
"""Table 3 analogue from finished runs, without running anything.

    python scripts/table3_runs.py --isolated runs/t3/isolated_gss_108 --clutter runs/t3/clutter_30 \\
        --detector physics-oracle --detector oracle --detector antipodal --detector baseline \\
        --detector full --detector full+obs --pair baseline,full --pair baseline,full+obs ...

Each ``--isolated`` / ``--clutter`` folder holds one finished ``sbgrasp trials`` run per detector
(``FOLDER/<detector>``, e.g. what ``scripts/ceiling.sh`` and the README's commands write). A run
that is missing or unfinished is shown as such, never estimated. Rates carry Wilson 95 %
intervals; ``--pair A,B`` adds ``sbgrasp compare``'s paired test of B against A (exact McNemar on
isolated trials, paired bootstrap over scenes for clutter SR / SCR), with the interval and the
p-value of the same method. Failure attribution appears where the run recorded it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sbgrasp.trials.compare import compare_runs
from sbgrasp.trials.formatting import interval, p_value


def _summary(folder: Path | None, det: str) -> dict | None:
    """The run's summary when it finished every requested trial, else None."""
    if folder is None:
        return None
    run = folder / det
    try:
        s = json.loads((run / "summary.json").read_text())
        cfg = json.loads((run / "config.json").read_text())
    except (OSError, ValueError):
        return None
    return s if s.get("trials_finished") == cfg.get("trials_requested") else None


def _rate(s: dict | None, key: str, k: str, n: str) -> str:
    if s is None:
        return "not run"
    if s.get(key) is None:
        return "n/a"
    return f"{100 * s[key]:.1f}{interval(s.get(key + '_ci95'))} ({s[k]}/{s[n]})"


def _attribution(s: dict | None) -> str:
    fa = (s or {}).get("failure_attribution") or {}
    if not fa:
        return "-"
    return f"{fa.get('detector', 0)} detector / {fa.get('cell', 0)} cell"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--isolated", type=Path, help="folder of isolated runs, one per detector")
    ap.add_argument("--clutter", type=Path, help="folder of clutter runs, one per detector")
    ap.add_argument("--detector", action="append", required=True)
    ap.add_argument("--pair", action="append", default=[], help="A,B: paired comparison of B against A")
    a = ap.parse_args(argv)
    rows = ["| detector | isolated SR % [95 % CI] (k/n) | clutter SR % [95 % CI] (k/n) | "
            "clutter SCR % [95 % CI] (k/n) | clutter failures attributed |", "|---|---|---|---|---|"]
    for det in a.detector:
        i, c = _summary(a.isolated, det), _summary(a.clutter, det)
        rows.append(f"| {det} | {_rate(i, 'sr', 'successes', 'attempts')} | "
                    f"{_rate(c, 'sr', 'successes', 'attempts')} | "
                    f"{_rate(c, 'scr', 'objects_removed', 'objects_placed')} | {_attribution(c)} |")
    if a.pair:
        rows += ["", "| comparison (B vs A) | figure | A % | B % | B - A [95 % CI] | p | test |",
                 "|---|---|---|---|---|---|---|"]
    for pair in a.pair:
        da, db = pair.split(",")
        for kind, folder in (("isolated", a.isolated), ("clutter", a.clutter)):
            if _summary(folder, da) is None or _summary(folder, db) is None:
                continue
            r = compare_runs(folder / da, folder / db, quiet=True)
            for fig, t in r["tests"].items():
                if kind == "isolated" and fig == "sr" and "first_attempt_sr" in r["tests"]:
                    continue  # one attempt per trial: the same figure, shown with its exact test
                lo, hi = t["ci95"] if t.get("ci95") else (None, None)
                ci = "" if lo is None else f" [{100 * lo:+.1f}, {100 * hi:+.1f}]"
                rows.append(f"| {db} vs {da} ({kind}) | {fig} | {100 * t['a']:.1f} | {100 * t['b']:.1f} | "
                            f"{100 * t['diff']:+.1f}{ci} | {p_value(t['p'])} | {t['test']} |")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""Table 3 analogue: isolated SR and cluttered SR / SCR of several detectors in the simulated cell.

    python scripts/sim_table.py OUT --detector LABEL=SPEC [--detector ...] [--pair A,B ...]
                                [--scenes 10] [--trials N] [--workers 2]
                                [--isolated PROTOCOL] [--clutter PROTOCOL] [--only isolated|clutter]

Each detector runs the protocols (default ``benchmarks/protocols/isolated.json``: 10 GSS
objects x 3 resting poses, one attempt each; ``clutter.json``: 5-6 GSS/GDS objects per
scene, at most 8 attempts; ``--isolated`` / ``--clutter`` name other protocol files in that
folder or paths, e.g. ``isolated_120`` / ``clutter_20``; ``--scenes`` overrides the clutter
protocol's scene count) on the same seeds, into ``OUT/<LABEL>/{isolated,clutter}``
(resumable: re-running continues unfinished runs). ``--pair A,B`` adds the paired
comparison of B against A (``sbgrasp compare``: exact McNemar on isolated first attempts,
paired bootstrap over scenes for clutter SR / SCR). Writes ``OUT/table3.md`` and
``OUT/table3.json``; Wilson 95 % intervals throughout.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}"


def _protocol_path(name: str) -> Path:
    p = Path(name)
    if p.is_file():
        return p
    root = Path(__file__).resolve().parents[1] / "benchmarks" / "protocols"
    q = root / (name if name.endswith(".json") else f"{name}.json")
    if not q.is_file():
        raise SystemExit(f"no protocol {name!r} (not a file, not in {root})")
    return q


def run_detector(label: str, spec: str, out: Path, scenes: int | None, trials: int | None, workers: int,
                 protocols: dict | None = None, kinds=("isolated", "clutter")) -> dict:
    from sbgrasp.trials.protocol import Protocol
    from sbgrasp.trials.runner import RunOptions, run_trials

    protocols = protocols or {"isolated": "isolated", "clutter": "clutter"}
    res = {}
    for kind in kinds:
        proto = Protocol.load(_protocol_path(protocols[kind]))
        if kind == "clutter" and scenes is not None:
            proto = proto.with_overrides(scenes=scenes)
        d = out / label / kind
        res[kind] = run_trials(proto, spec, RunOptions(out_dir=str(d), workers=workers, resume=(d / "config.json").exists(),
                                                       limit=trials if kind == "isolated" else None, progress=True))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--detector", action="append", required=True, help="LABEL=SPEC")
    ap.add_argument("--pair", action="append", default=[], help="A,B: paired comparison of B against A")
    ap.add_argument("--scenes", type=int, default=None, help="clutter scenes (default: the protocol's)")
    ap.add_argument("--isolated", default="isolated", help="isolated protocol (name in benchmarks/protocols or path)")
    ap.add_argument("--clutter", default="clutter", help="clutter protocol (name in benchmarks/protocols or path)")
    ap.add_argument("--only", choices=("isolated", "clutter"), default=None, help="run one kind only")
    ap.add_argument("--trials", type=int, default=None, help="isolated: first N trials only")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    from sbgrasp.trials.compare import compare_runs
    from sbgrasp.trials.formatting import interval as _ci
    from sbgrasp.trials.formatting import p_value as _p

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    dets = [tuple(d.split("=", 1)) if "=" in d else (d, d) for d in a.detector]
    kinds = (a.only,) if a.only else ("isolated", "clutter")
    protocols = {"isolated": a.isolated, "clutter": a.clutter}
    summaries = {label: run_detector(label, spec, out, a.scenes, a.trials, a.workers, protocols, kinds)
                 for label, spec in dets}
    if a.only:
        print(json.dumps({label: {k: summaries[label][a.only].get(k) for k in ("sr", "successes", "attempts", "scr")}
                          for label, _ in dets}, indent=1))
        return 0
    lines = ["| detector | isolated SR % [95 % CI] (k/n) | clutter SR % [95 % CI] (k/n) | clutter SCR % [95 % CI] (k/n) |",
             "|---|---|---|---|"]
    for label, spec in dets:
        i, c = summaries[label]["isolated"], summaries[label]["clutter"]
        lines.append(
            f"| {label} (`{spec}`) | {_pct(i['sr'])}{_ci(i.get('sr_ci95'))} ({i['successes']}/{i['attempts']}) | "
            f"{_pct(c['sr'])}{_ci(c.get('sr_ci95'))} ({c['successes']}/{c['attempts']}) | "
            f"{_pct(c.get('scr'))}{_ci(c.get('scr_ci95'))} ({c.get('objects_removed')}/{c.get('objects_placed')}) |")
    comparisons = {}
    if a.pair:
        lines += ["", "| comparison (B vs A) | figure | A | B | B - A [95 % CI] | p (two-sided) | test |",
                  "|---|---|---|---|---|---|---|"]
    for pair in a.pair:
        la, lb = pair.split(",")
        for kind in ("isolated", "clutter"):
            r = compare_runs(out / la / kind, out / lb / kind, quiet=True)
            comparisons[f"{lb}_vs_{la}_{kind}"] = r
            for fig, t in r["tests"].items():
                lines.append(f"| {lb} vs {la} ({kind}) | {fig} | {_pct(t['a'])} | {_pct(t['b'])} | "
                             f"{100 * t['diff']:+.1f}{_ci(t['ci95'])} | {_p(t['p'])} | {t['test']} |")
    text = "\n".join(lines) + "\n"
    (out / "table3.md").write_text(text)
    (out / "table3.json").write_text(json.dumps({"summaries": summaries, "comparisons": comparisons,
                                                 "detectors": dict(dets)}, indent=1, default=str))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

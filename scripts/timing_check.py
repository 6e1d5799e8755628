"""Paired check of the attempt-timing settings: a protocol run with the legacy timing and with the
defaults, then the simulated seconds per attempt and the outcomes of the pair.

For each dev protocol named, writes a copy with the legacy values (``AttemptConfig.LEGACY_TIMING``
and ``sleep_threshold`` 0) and with each ``--variant`` (default: the defaults; ``holdonly``,
``approachonly``, ``binonly``: one new setting alone; ``legacy1step``: the null control, the
legacy timing with one simulation step more of the hold, whose difference from the legacy run
is what chaotic divergence alone gives) into OUT/protocols,
runs ``sbgrasp trials`` with both (one worker, the antipodal detector unless ``--detector``),
resuming what is there, and prints the mean simulated seconds per executed attempt, then runs
``scripts/same_outcomes.py`` and ``sbgrasp compare`` on each pair. docs/guide/cell.md
("Simulated time per attempt") gives its figures.

Run: python scripts/timing_check.py --out runs/timing isolated_shapes isolated_cans clutter clutter_30
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {
    "legacy": ({"waypoint_settle": True, "hold_rest_s": 0.0, "bin_release": "open"}, {"sleep_threshold": 0.0}),
    "holdonly": ({"waypoint_settle": True, "bin_release": "open"}, {"sleep_threshold": 0.0}),
    "approachonly": ({"hold_rest_s": 0.0, "bin_release": "open"}, {"sleep_threshold": 0.0}),
    "binonly": ({"waypoint_settle": True, "hold_rest_s": 0.0}, {"sleep_threshold": 0.0}),
    "dwell": ({"waypoint_settle": True}, {}),
    # the null control: the legacy timing with one 1/240 s step more of the hold after the lift,
    # which changes no outcome by itself but perturbs the state, so that a clutter run diverges
    # from the legacy one as any variant does: the spread that chaos alone gives
    "legacy1step": ({"waypoint_settle": True, "hold_rest_s": 0.0, "bin_release": "open",
                     "hold_after_lift_s": 1.0 + 1.0 / 240.0}, {"sleep_threshold": 0.0}),
    "nosleep": ({}, {"sleep_threshold": 0.0}),
    "new": ({}, {}),
}


def protocol_file(name: str, variant: str, folder: Path) -> Path:
    """The protocol ``name`` with the variant's attempt and physics settings, written into ``folder``."""
    data = json.loads((ROOT / "benchmarks" / "protocols" / f"{name}.json").read_text())
    if data.get("split") == "test":
        raise SystemExit(f"{name} is a test protocol: timing choices are checked on dev protocols only")
    attempt, physics = VARIANTS[variant]
    data["attempt"] = {**data.get("attempt", {}), **attempt}
    data["physics"] = {**data.get("physics", {}), **physics}
    data["name"] = f"{name}_{variant}"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}_{variant}.json"
    path.write_text(json.dumps(data, indent=1) + "\n")
    return path


def mean_sim_s(run: Path) -> tuple[float, int]:
    rows = [json.loads(line) for line in (run / "attempts.jsonl").read_text().splitlines() if line.strip()]
    executed = [r for r in rows if "sim_phases_s" in r]
    return sum(r["sim_time_s"] for r in executed) / max(1, len(executed)), len(executed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("protocols", nargs="+", help="dev protocol names (benchmarks/protocols/<name>.json)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--detector", default="antipodal")
    ap.add_argument("--variant", action="append", choices=[v for v in VARIANTS if v != "legacy"],
                    help="what is compared with the legacy timing, repeatable (default: every default); "
                         "holdonly / approachonly / binonly: one setting alone; nosleep: all but sleeping; "
                         "dwell: the defaults with the dwell after every waypoint")
    ap.add_argument("--workers", type=int, default=1, help="workers per run (outcomes do not depend on it)")
    args = ap.parse_args()
    out = Path(args.out)
    for name in args.protocols:
        runs = {}
        variants = args.variant or ["new"]
        for variant in ("legacy", *variants):
            proto = protocol_file(name, variant, out / "protocols")
            run = out / f"{name}_{variant}"
            kind = json.loads(proto.read_text())["kind"]
            cmd = [sys.executable, "-m", "sbgrasp.cli", "trials", kind, "--protocol", str(proto), "--detector",
                   args.detector, "--workers", str(args.workers), "--no-report", "--out", str(run)]
            if run.exists():
                cmd.append("--resume")
            subprocess.run(cmd, check=True)
            runs[variant] = run
        for variant, run in runs.items():
            s, n = mean_sim_s(run)
            print(f"{name} {variant}: {s:.3f} simulated s per executed attempt ({n} attempts)")
        for variant in variants:
            pair = [str(runs["legacy"]), str(runs[variant])]
            subprocess.run([sys.executable, str(ROOT / "scripts" / "same_outcomes.py"), *pair])
            subprocess.run([sys.executable, "-m", "sbgrasp.cli", "compare", *pair])


if __name__ == "__main__":
    main()

"""``sbgrasp bench run|check|update``."""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path


def register(sub) -> None:
    b = sub.add_parser("bench", help="regression benchmarks: run a suite, check it against the reference")
    bs = b.add_subparsers(dest="bench_command", metavar="SUBCOMMAND")
    r = bs.add_parser("run", help="measure a suite's figures into OUT/figures.json")
    r.add_argument("--suite", default="ci")
    r.add_argument("--out", required=True)
    r.set_defaults(func=run_cmd)
    c = bs.add_parser("check", help="compare measured figures with the stored reference (non-zero exit on regression)")
    c.add_argument("dir", help="the --out of `bench run`")
    c.add_argument("--against", help="reference JSON (default benchmarks/reference/<suite>.json)")
    c.set_defaults(func=check_cmd)
    u = bs.add_parser("update", help="make measured figures the new reference, recording why")
    u.add_argument("dir")
    u.add_argument("--why", required=True, help="the intended change that moved the figures")
    u.add_argument("--reference", help="reference JSON to write (default benchmarks/reference/<suite>.json)")
    u.set_defaults(func=update_cmd)
    b.set_defaults(func=lambda args: (b.print_help(), 2)[1])


def run_cmd(args) -> int:
    from sbgrasp.bench.run import run_suite
    from sbgrasp.bench.suite import load_suite

    figures = run_suite(load_suite(args.suite), args.out)
    print(f"wrote {Path(args.out) / 'figures.json'} ({len(figures['quality'])} quality figures, "
          f"{len(figures.get('speed', {}).get('probes', {}))} speed probes)")
    return 0


def _reference_path(suite_name: str, given: str | None) -> Path:
    from sbgrasp.bench.suite import reference_dir

    return Path(given) if given else reference_dir() / f"{suite_name}.json"


def check_cmd(args) -> int:
    from sbgrasp.bench.check import check, format_table, load_json, write_check_report
    from sbgrasp.bench.suite import load_suite

    figures = load_json(Path(args.dir) / "figures.json")
    suite = load_suite(figures["suite"])
    reference = load_json(_reference_path(figures["suite"], args.against))
    verdicts = check(figures, reference, suite.alpha, suite.speed_tolerance)
    print(format_table(verdicts))
    md = write_check_report(verdicts, figures, reference, Path(args.dir))
    fails = [v.figure for v in verdicts if v.verdict in ("FAIL", "missing")]
    print(f"\n{'REGRESSION: ' + ', '.join(fails) if fails else 'no regression'} (report: {md})")
    return 1 if fails else 0


def update_cmd(args) -> int:
    from sbgrasp.bench.check import load_json

    figures = load_json(Path(args.dir) / "figures.json")
    ref = dict(figures)
    ref["why"] = args.why
    ref["updated"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    path = _reference_path(figures["suite"], args.reference)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(ref, indent=1) + "\n")
    print(f"reference {path} updated from {args.dir}: {args.why}")
    return 0

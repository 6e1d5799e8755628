"""``sbgrasp bench run|check|update``."""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path


def register(sub) -> None:
    from sbgrasp.cli_support import needs_subcommand

    b = sub.add_parser("bench", help="regression benchmarks: run a suite, check it against the reference")
    bs = b.add_subparsers(dest="bench_command", metavar="SUBCOMMAND")
    r = bs.add_parser("run", help="measure a suite's figures into OUT/figures.json")
    r.add_argument("--suite", default="ci", metavar="NAME|FILE",
                   help="a suite name in benchmarks/suites (ci: the CI regression suite, full: the paper-scale "
                        "protocols) or a suite JSON file (default ci)")
    r.add_argument("--out", required=True, help="output folder (figures.json, runs/, ap/); a rerun resumes its runs")
    r.set_defaults(func=run_cmd)
    c = bs.add_parser("check", help="compare measured figures with the stored reference (exit 1 on a regression)")
    c.add_argument("dir", metavar="DIR", help="the --out of `bench run`")
    c.add_argument("--against", help="reference JSON (default benchmarks/reference/<suite>.json)")
    c.set_defaults(func=check_cmd)
    u = bs.add_parser("update", help="make measured figures the new reference, recording why")
    u.add_argument("dir", metavar="DIR", help="the --out of `bench run`")
    u.add_argument("--why", required=True, help="the intended change that moved the figures")
    u.add_argument("--reference", help="reference JSON to write (default benchmarks/reference/<suite>.json)")
    u.add_argument("--merge-speed", action="store_true",
                   help="keep the reference's quality and AP figures and take, per speed probe, the larger "
                        "ratio of the reference's and this run's: a speed reference for several machine "
                        "types (CPUs differ in how fast the reference workload runs next to the probes)")
    u.add_argument("--new-quality", action="store_true",
                   help="with --merge-speed: take this run's quality and AP figures and settings (an intended "
                        "change moved them) and still keep, per speed probe, the larger ratio")
    u.set_defaults(func=update_cmd)
    b.set_defaults(func=needs_subcommand(b))


def _load_suite(name_or_path: str):
    from sbgrasp.bench.suite import SuiteError, load_suite
    from sbgrasp.cli_support import UserError

    p = Path(name_or_path)
    if p.is_dir():
        raise UserError(f"--suite {name_or_path} is a folder; give a suite name or a suite JSON file")
    try:
        return load_suite(name_or_path)
    except SuiteError:
        raise
    except (AttributeError, TypeError, ValueError) as exc:  # e.g. a JSON list instead of an object
        raise UserError(f"suite {name_or_path}: malformed suite ({' '.join(str(exc).split())}); "
                        "expected a JSON object with name, quality, probes, ...") from exc


def _figures(run_dir: str) -> dict:
    """OUT/figures.json of `bench run`, checked enough for check / update."""
    from sbgrasp.bench.check import load_json
    from sbgrasp.cli_support import UserError, check_input_dir

    check_input_dir(run_dir, "DIR", "folder (the --out of `sbgrasp bench run`)")
    path = Path(run_dir) / "figures.json"
    if not path.is_file():
        raise UserError(f"{run_dir} has no figures.json; is it the --out of `sbgrasp bench run` (finished)?")
    figures = load_json(path)
    if not isinstance(figures, dict) or not isinstance(figures.get("suite"), str):
        raise UserError(f"{path} is not a `bench run` figures file (no 'suite' entry)")
    return figures


def run_cmd(args) -> int:
    from sbgrasp.bench.run import run_suite
    from sbgrasp.cli_support import check_output_dir

    suite = _load_suite(args.suite)
    check_output_dir(args.out)
    figures = run_suite(suite, args.out)
    print(f"wrote {Path(args.out) / 'figures.json'} ({len(figures['quality'])} quality figures, "
          f"{len(figures.get('speed', {}).get('probes', {}))} speed probes)")
    return 0


def _reference_path(suite_name: str, given: str | None) -> Path:
    from sbgrasp.bench.suite import reference_dir

    return Path(given) if given else reference_dir() / f"{suite_name}.json"


def check_cmd(args) -> int:
    from sbgrasp.bench.check import check, format_table, load_json, write_check_report
    from sbgrasp.cli_support import UserError

    figures = _figures(args.dir)
    suite = _load_suite(figures["suite"])
    reference = load_json(_reference_path(figures["suite"], args.against))
    if not isinstance(reference, dict):
        raise UserError(f"reference {_reference_path(figures['suite'], args.against)} is not a JSON object")
    verdicts = check(figures, reference, suite.alpha, suite.speed_tolerance)
    print(format_table(verdicts))
    md = write_check_report(verdicts, figures, reference, Path(args.dir))
    fails = [v.figure for v in verdicts if v.verdict in ("FAIL", "missing")]
    print(f"\n{'REGRESSION: ' + ', '.join(fails) if fails else 'no regression'} (report: {md})")
    return 1 if fails else 0


def update_cmd(args) -> int:
    from sbgrasp.cli_support import UserError, check_output_file

    if not args.why.strip():
        raise UserError("--why must say which intended change moved the figures")
    figures = _figures(args.dir)
    if args.reference:
        check_output_file(args.reference, "--reference")
    path = _reference_path(figures["suite"], args.reference)
    if args.new_quality and not args.merge_speed:
        raise UserError("--new-quality goes with --merge-speed (without it the whole run becomes the reference)")
    if args.merge_speed:
        ref = merge_speed(_existing_reference(path), figures)
        if args.new_quality:
            ref = {**figures, "speed": ref["speed"]}
    else:
        ref = dict(figures)
    ref["why"] = args.why
    ref["updated"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(ref, indent=1) + "\n")
    print(f"reference {path} updated from {args.dir}: {args.why}")
    return 0


def _existing_reference(path: Path) -> dict:
    from sbgrasp.bench.check import load_json
    from sbgrasp.cli_support import UserError

    if not path.is_file():
        raise UserError(f"--merge-speed needs an existing reference; {path} does not exist")
    ref = load_json(path)
    if not isinstance(ref, dict):
        raise UserError(f"reference {path} is not a JSON object")
    return ref


def merge_speed(reference: dict, figures: dict) -> dict:
    """``reference`` with, per speed probe, the entry of the larger ratio (``reference``'s or
    ``figures``'), each marked with the run it came from (``measured``: that run's ``created``);
    quality and AP figures stay the reference's. A probe only one side has is kept as it is."""
    out = dict(reference)
    old = (reference.get("speed") or {}).get("probes") or {}
    new = (figures.get("speed") or {}).get("probes") or {}
    merged = {}
    for pid in list(old) + [p for p in new if p not in old]:
        a, b = old.get(pid), new.get(pid)
        if a is not None and "measured" not in a:
            a = {**a, "measured": reference.get("created")}
        if b is not None:
            b = {**b, "measured": figures.get("created")}
        merged[pid] = b if a is None or (b is not None and b["ratio"] > a["ratio"]) else a
    runs = list((reference.get("speed") or {}).get("merged_from") or [reference.get("created")])
    out["speed"] = {"reference_s": (reference.get("speed") or {}).get("reference_s"), "probes": merged,
                    "merged_from": runs + [figures.get("created")]}
    return out

"""``sbgrasp trials``, ``sbgrasp compare`` and ``sbgrasp report``: run protocols and read results."""

from __future__ import annotations

import json


DETECTOR_HELP = (
    "the detector: a built-in name (antipodal, oracle, physics-oracle), a learned detector with "
    "the shipped weights (baseline, full, full+fs, full+obs), NAME@WEIGHTS (a learned detector with "
    "other weights, e.g. full@runs/train/full/final.pt), module:callable (your class, detector "
    "object or function), or npy:DIR (precomputed DIR/trial{T:04d}_attempt{A:02d}.npy grasps)")


def register(sub) -> None:
    from sbgrasp.cli import non_negative_int, positive_int

    p = sub.add_parser("trials", help="run the isolated or clutter grasp-trial protocol with a detector",
                       description="Run a trial protocol with a detector into a results directory "
                                   "(config.json, attempts.jsonl, trials.jsonl, summary.json, report.md/html). "
                                   "Exit status 0; 1 when every trial errored; 2 for a bad argument or file.")
    p.add_argument("kind", choices=["isolated", "clutter"], help="the protocol kind")
    p.add_argument("--detector", required=True, help=DETECTOR_HELP)
    p.add_argument("--out", required=True,
                   help="results directory (new, or a killed run's with --resume)")
    p.add_argument("--protocol", help="protocol JSON (default benchmarks/protocols/<kind>.json)")
    p.add_argument("--trials", type=positive_int, metavar="N", help="run only the first N trials (N >= 1)")
    p.add_argument("--scenes", type=positive_int, metavar="N", help="clutter: number of scenes (N >= 1)")
    p.add_argument("--seed", type=non_negative_int, help="override the protocol seed")
    p.add_argument("--objects", nargs="+", metavar="NAME", help="override the protocol's object list")
    p.add_argument("--noise", choices=["d435", "kinect", "dexnet", "none"], help="override the depth noise model")
    p.add_argument("--workers", type=positive_int, default=1, metavar="N",
                   help="parallel worker processes (default 1)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="where trials run: local worker processes (default) or a Ray cluster")
    p.add_argument("--address", help="Ray cluster address, with --backend ray (default: start a local Ray on loopback)")
    p.add_argument("--video", choices=["none", "failures", "all"], default="none",
                   help="record MP4 videos of no trial (default), the failed ones, or all")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out (same protocol and detector); a larger --trials extends it")
    p.add_argument("--detector-arg", action="append", default=[], metavar="KEY=JSON",
                   help="keyword argument for the detector (repeatable), value parsed as JSON "
                        "(else taken as a string), e.g. seed=3 or collision_detection=false")
    p.add_argument("--no-report", action="store_true", help="skip report.md / report.html")
    p.add_argument("--attribute-failures", action="store_true",
                   help="after each failed attempt, search the same scene state with the physics oracle and "
                        "record whether the cell had a succeeding grasp (slow: up to 10 rehearsals per failure)")
    p.set_defaults(func=run_trials_cmd)

    c = sub.add_parser("compare", help="paired comparison of two runs of the same protocol")
    c.add_argument("a", metavar="RUN_A", help="results directory of the first run")
    c.add_argument("b", metavar="RUN_B", help="results directory of the second run")
    c.add_argument("--json", action="store_true", help="print the comparison as JSON")
    c.add_argument("--report", help="also write a Markdown comparison report here")
    c.set_defaults(func=run_compare_cmd)

    r = sub.add_parser("report", help="(re)write summary.json and the report of a results directory")
    r.add_argument("run_dir", metavar="RUN_DIR", help="results directory of `sbgrasp trials`")
    r.set_defaults(func=run_report_cmd)


def _detector_kwargs(items: list[str]) -> dict:
    from sbgrasp.cli import UserError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UserError(f"--detector-arg needs KEY=VALUE, got {item!r}")
        if not key.isidentifier():
            raise UserError(f"--detector-arg {item!r}: {key!r} is not a keyword name")
        if key in out:
            raise UserError(f"--detector-arg {key} is given twice")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _run_dir(path: str, what: str = "run directory") -> str:
    """A results directory argument: exists and is a directory (the loaders say what else is wrong)."""
    from pathlib import Path

    from sbgrasp.cli import UserError

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{path} is a file, not a {what}")
    if not p.exists():
        raise UserError(f"{path}: no such {what}")
    return path


def _last_line(text) -> str:
    lines = [line.strip() for line in str(text or "").strip().splitlines() if line.strip()]
    return lines[-1] if lines else "no message"


def _pct(x) -> str:
    return "n/a" if x is None else f"{x:.1%}"


def run_trials_cmd(args) -> int:
    from sbgrasp.cli import RunFailedError, UserError
    from sbgrasp.trials.protocol import resolve_protocol
    from sbgrasp.trials.runner import RunOptions, run_trials

    if args.kind == "isolated" and args.scenes is not None:
        raise UserError("--scenes applies to clutter runs; an isolated run takes --trials N")
    if args.address and args.backend != "ray":
        raise UserError("--address is the Ray cluster's address; it needs --backend ray")
    kwargs = _detector_kwargs(args.detector_arg)
    proto = resolve_protocol(args.kind, args.protocol)
    over = {"seed": args.seed, "noise": args.noise, "objects": tuple(args.objects) if args.objects else None}
    if args.kind == "clutter" and args.scenes is not None:
        over["scenes"] = args.scenes
    proto = proto.with_overrides(**over)
    opts = RunOptions(out_dir=args.out, limit=args.trials, workers=args.workers, backend=args.backend,
                      ray_address=args.address, video=args.video, resume=args.resume,
                      detector_kwargs=kwargs, report=not args.no_report,
                      attribute_failures=args.attribute_failures)
    summary = run_trials(proto, args.detector, opts)
    errored = int(summary.get("trials_errored") or 0)
    if not summary.get("trials") and errored:
        first = (summary.get("errors") or [{}])[0]
        raise RunFailedError(f"every trial errored ({errored} of {errored}); trial {first.get('trial')}: "
                             f"{_last_line(first.get('error'))} (all errors: {args.out}/trials.jsonl)")
    lo, hi = (summary.get("sr_ci95") or [None, None])[:2]
    line = (f"{summary.get('protocol')} / {summary.get('detector')}: SR {_pct(summary.get('sr'))} "
            f"({summary.get('successes', 0)}/{summary.get('attempts', 0)}"
            + (f", 95% CI {_pct(lo)}-{_pct(hi)}" if lo is not None and hi is not None else "") + ")")
    if summary.get("scr") is not None:
        line += f", SCR {_pct(summary['scr'])} ({summary['objects_removed']}/{summary['objects_placed']})"
    if errored:
        line += f", {errored} trial(s) errored"
    print(line)
    print(f"results in {args.out} (summary.json, attempts.jsonl"
          + (", report.md, report.html)" if not args.no_report else ")"))
    return 0


def run_compare_cmd(args) -> int:
    from sbgrasp.cli import EXIT_USER_ERROR
    from sbgrasp.trials.compare import run_compare
    from sbgrasp.trials.results import load_config

    for path in (args.a, args.b):
        load_config(_run_dir(path))  # a missing or foreign directory: one line, exit 2
    rc = run_compare(args)
    # run_compare returns 1 when a run cannot be read (it printed why): a user error here
    return EXIT_USER_ERROR if rc == 1 else rc


def run_report_cmd(args) -> int:
    from sbgrasp.trials.report import write_report
    from sbgrasp.trials.results import load_config
    from sbgrasp.trials.summary import write_summary

    load_config(_run_dir(args.run_dir))
    write_summary(args.run_dir)
    md, html = write_report(args.run_dir)
    print(f"wrote {md} and {html}")
    return 0

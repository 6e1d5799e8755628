"""``sbgrasp trials``, ``sbgrasp compare`` and ``sbgrasp report``: run protocols and read results."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("trials", help="run the isolated or clutter grasp-trial protocol with a detector")
    p.add_argument("kind", choices=["isolated", "clutter"])
    p.add_argument("--detector", required=True,
                   help="registered name (antipodal, oracle, ...), module:callable, or npy:DIR")
    p.add_argument("--out", required=True, help="results directory")
    p.add_argument("--protocol", help="protocol JSON (default benchmarks/protocols/<kind>.json)")
    p.add_argument("--trials", type=int, help="isolated: run only the first N trials")
    p.add_argument("--scenes", type=int, help="clutter: number of scenes")
    p.add_argument("--seed", type=int, help="override the protocol seed")
    p.add_argument("--objects", nargs="+", help="override the protocol's object list")
    p.add_argument("--noise", choices=["d435", "kinect", "dexnet", "none"], help="override the depth noise model")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray on loopback)")
    p.add_argument("--video", choices=["none", "failures", "all"], default="none")
    p.add_argument("--resume", action="store_true", help="continue a killed run in --out")
    p.add_argument("--detector-arg", action="append", default=[], metavar="KEY=JSON",
                   help="keyword argument for the detector (repeatable), value parsed as JSON")
    p.add_argument("--no-report", action="store_true")
    p.add_argument("--attribute-failures", action="store_true",
                   help="after each failed attempt, search the same scene state with the physics oracle and "
                        "record whether the cell had a succeeding grasp (slow: up to 10 rehearsals per failure)")
    p.set_defaults(func=run_trials_cmd)

    c = sub.add_parser("compare", help="paired comparison of two runs of the same protocol")
    c.add_argument("a")
    c.add_argument("b")
    c.add_argument("--json", action="store_true")
    c.add_argument("--report", help="also write a Markdown comparison report here")
    c.set_defaults(func=run_compare_cmd)

    r = sub.add_parser("report", help="(re)write summary.json and the report of a results directory")
    r.add_argument("run_dir")
    r.set_defaults(func=run_report_cmd)


def _detector_kwargs(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--detector-arg needs KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def run_trials_cmd(args) -> int:
    from sbgrasp.trials.protocol import resolve_protocol
    from sbgrasp.trials.runner import RunOptions, run_trials

    proto = resolve_protocol(args.kind, args.protocol)
    over = {"seed": args.seed, "noise": args.noise, "objects": tuple(args.objects) if args.objects else None}
    if args.kind == "clutter" and args.scenes:
        over["scenes"] = args.scenes
    proto = proto.with_overrides(**over)
    limit = args.trials if args.kind == "isolated" else None
    if args.kind == "clutter" and args.trials:
        limit = args.trials
    opts = RunOptions(out_dir=args.out, limit=limit, workers=args.workers, backend=args.backend,
                      ray_address=args.address, video=args.video, resume=args.resume,
                      detector_kwargs=_detector_kwargs(args.detector_arg), report=not args.no_report,
                      attribute_failures=args.attribute_failures)
    summary = run_trials(proto, args.detector, opts)
    line = (f"{summary.get('protocol')} / {summary.get('detector')}: SR {summary['sr']:.1%} "
            f"({summary['successes']}/{summary['attempts']}, 95% CI {summary['sr_ci95'][0]:.1%}-{summary['sr_ci95'][1]:.1%})")
    if summary.get("scr") is not None:
        line += f", SCR {summary['scr']:.1%} ({summary['objects_removed']}/{summary['objects_placed']})"
    if summary.get("trials_errored"):
        line += f", {summary['trials_errored']} trial(s) errored"
    print(line)
    print(f"results in {args.out} (summary.json, attempts.jsonl, report.md, report.html)")
    return 0


def run_compare_cmd(args) -> int:
    from sbgrasp.trials.compare import run_compare

    return run_compare(args)


def run_report_cmd(args) -> int:
    from sbgrasp.trials.report import write_report
    from sbgrasp.trials.summary import write_summary

    write_summary(args.run_dir)
    md, html = write_report(args.run_dir)
    print(f"wrote {md} and {html}")
    return 0

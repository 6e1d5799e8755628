"""``sbgrasp sweep``: the robustness sweep (:mod:`sbgrasp.trials.sweep`) on the command line."""

from __future__ import annotations

DEFAULT_LEVELS_TEXT = "0 0.25 0.5 0.75 1"


def register(sub) -> None:
    from sbgrasp.cli_support import positive_int

    p = sub.add_parser(
        "sweep", help="success rate of detectors as one realism factor goes from off to harsh",
        description="Robustness sweep: for each detector, factor and level, an ordinary trial run (as `sbgrasp "
                    "trials`, resumable) with the harsh values of that one factor scaled by the level and every "
                    "other factor off, all on the same protocol seed (paired across levels and detectors). Level "
                    "0 (the ideal cell) is run once per detector. Writes DIR/sweep.json (SR with 95 % intervals, "
                    "paired tests against level 0, the level where SR falls below 80 %), DIR/report.md and "
                    "DIR/plots/<factor>.png; runs in DIR/ideal/<detector>/ and DIR/<factor>/<detector>/level_<x>/. "
                    "Exit status 0; 1 when a run failed or trials errored (--resume runs them again); 2 for a bad "
                    "argument. docs/guide/realism.md#robustness-sweeps",
    )
    p.add_argument("kind", choices=["isolated", "clutter"], help="the protocol kind")
    p.add_argument("--protocol", help="protocol JSON (default benchmarks/protocols/<kind>.json); its own realism "
                                      "field is replaced by the sweep's")
    p.add_argument("--detector", nargs="+", metavar="D",
                   help="one or more detectors (as for `sbgrasp trials --detector`: antipodal, oracle, "
                        "physics-oracle, baseline, full, full+fs, full+obs, NAME@WEIGHTS, module:callable, ...)")
    p.add_argument("--factor", nargs="+", metavar="F",
                   help="one or more realism factors: camera, stereo, execution, objects, gripper, or all")
    p.add_argument("--levels", nargs="+", type=float, metavar="X",
                   help=f"the levels (default {DEFAULT_LEVELS_TEXT}): 0 must be among them; 1 is the harsh "
                        "values; camera, stereo and execution go up to 2, objects and gripper stop at 1")
    p.add_argument("--out", required=True, help="the sweep directory (new, or a sweep's with --resume)")
    p.add_argument("--workers", type=positive_int, default=1, metavar="N",
                   help="parallel worker processes of each run (default 1)")
    p.add_argument("--trials", type=positive_int, metavar="N", help="run only the first N trials of each run")
    p.add_argument("--scenes", type=positive_int, metavar="N", help="clutter: number of scenes (N >= 1)")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep in --out (same protocol): unfinished runs are resumed, finished ones "
                        "kept; detectors, factors and levels given are added to the sweep's; a larger --trials "
                        "extends every run")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing: rebuild sweep.json, report.md and the plots of --out from its finished runs")
    p.add_argument("--combine", nargs="+", metavar="DIR",
                   help="run nothing: one sweep.json, report.md and plots in --out from these sweeps' sweep.json "
                        "(the same protocol, seed, levels, trials and harsh values; other detectors)")
    p.add_argument("--supersede", action="store_true",
                   help="with --combine: a detector in several sweeps is taken from the last one given (a re-run), "
                        "and the report names the sweep it replaced")
    p.add_argument("--no-run-reports", action="store_true",
                   help="skip each run's own report.md / report.html (the sweep's report is written)")
    p.set_defaults(func=run_sweep_cmd)


def run_sweep_cmd(args) -> int:
    from sbgrasp.cli_support import RunFailedError, UserError
    from sbgrasp.trials import sweep as sw

    if args.combine:
        given = _run_options_given(args) + (["--report-only"] if args.report_only else [])
        if given:
            raise UserError(f"--combine writes the report of finished sweeps; it takes no {', '.join(given)}")
        try:
            kind = sw.combine_sweeps(args.combine, args.out, write=False, supersede=args.supersede)["kind"]
            if kind != args.kind:
                raise UserError(f"the sweeps combined are of kind {kind}, not {args.kind}")
            result = sw.combine_sweeps(args.combine, args.out, supersede=args.supersede)
        except sw.SweepError as e:
            raise UserError(str(e)) from None
        _print_result(result, args.out)
        return 0
    if args.supersede:
        raise UserError("--supersede applies to --combine")
    if args.report_only:
        given = _run_options_given(args)
        if given:
            raise UserError(f"--report-only rebuilds the report of the sweep in --out; it takes no {', '.join(given)}")
        plan = sw.load_plan(args.out)
        if plan.kind != args.kind:
            raise UserError(f"{args.out} holds a sweep of kind {plan.kind}, not {args.kind}")
        result = sw.build_sweep(args.out, plan=plan)
        _print_result(result, args.out)
        return 0
    if args.kind == "isolated" and args.scenes is not None:
        raise UserError("--scenes applies to clutter sweeps; an isolated sweep takes --trials N")
    if not args.detector:
        raise UserError("give --detector D [D ...]: the detectors to sweep (e.g. --detector antipodal oracle)")
    if not args.factor:
        raise UserError("give --factor F [F ...]: camera, stereo, execution, objects, gripper, or all")
    # everything cheap first: names, levels, the directory; then the protocol and the detectors
    factors = sw.check_factors(args.factor)
    sw.check_levels(args.levels, factors)
    sw.check_detectors(args.detector, load=False)
    sw.check_sweep_dir(args.out, args.resume)
    from sbgrasp.trials.protocol import resolve_protocol

    proto = resolve_protocol(args.kind, args.protocol)
    if args.kind == "clutter" and args.scenes is not None:
        proto = proto.with_overrides(scenes=args.scenes)
    plan = sw.make_plan(args.kind, proto, args.detector, factors, args.levels, args.trials)
    if plan.realism_given not in (None, "ideal"):
        print(f"sbgrasp sweep: the protocol's realism ({plan.realism_given}) is replaced by the sweep's "
              "(one factor at a time, every other off)", flush=True)
    result = sw.run_sweep(plan, args.out, workers=args.workers, resume=args.resume,
                          run_reports=not args.no_run_reports)
    _print_result(result, args.out)
    if result.get("failed"):
        first = result["failed"][0]
        raise RunFailedError(f"{len(result['failed'])} run(s) failed (first: {first['path']}: {first['error']}); "
                             f"the rest is in {args.out}; rerun the command with --resume to finish the sweep")
    errored = sum(p["trials_errored"] for p in result["points"] if p["factor"] == result["factors"][0]
                  or p["level"] != 0.0)
    if errored:
        raise RunFailedError(f"{errored} trial(s) errored (listed in the runs' trials.jsonl); rerun the command "
                             "with --resume to run them again")
    return 0


def _run_options_given(args) -> list[str]:
    """The options of a sweep that runs trials which this invocation gives (refused where nothing runs)."""
    return [o for o, v in (("--detector", args.detector), ("--factor", args.factor), ("--levels", args.levels),
                           ("--trials", args.trials), ("--scenes", args.scenes), ("--protocol", args.protocol))
            if v is not None] + (["--resume"] if args.resume else [])


def _print_result(result: dict, out: str) -> None:
    n_missing = len(result.get("missing") or [])
    for c in result.get("thresholds") or []:
        level = c["level"]
        where = (f"below {100 * result['threshold']:.0f} % from level {level:.2f}" if c["status"] == "reached"
                 else c["status"])
        print(f"{c['factor']} / {c['detector']}: {where}")
    print(f"sweep in {out} (sweep.json, report.md, plots/)"
          + (f"; {n_missing} run(s) missing or unfinished (--resume finishes them)" if n_missing else ""))

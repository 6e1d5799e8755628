"""``sbgrasp experiments run|render``: the results tables, run and rendered from experiment specs."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def register(sub) -> None:
    from sbgrasp.cli_support import needs_subcommand, positive_int

    e = sub.add_parser("experiments", help="results tables: run the runs behind them, render them from the runs",
                       description="Each results table is declared in a spec (experiments/*.json): its runs "
                                   "(protocol, overrides, detector, weights), the comparisons planned before the "
                                   "runs, the AP models. `run` runs or resumes what is missing; `render` writes "
                                   "each table (docs/results/<name>/table.md, table.json, plots) and the README's "
                                   "headline block from the committed runs; `render --check` (CI) fails when a "
                                   "committed table differs from what its runs give.")
    es = e.add_subparsers(dest="experiments_command", metavar="SUBCOMMAND")
    r = es.add_parser("run", help="run or resume the runs and AP reports a spec names, then render it")
    r.add_argument("spec", metavar="SPEC", help="an experiment spec (experiments/<name>.json)")
    r.add_argument("--workers", type=positive_int, default=2, help="trial worker processes (default 2)")
    r.add_argument("--only", nargs="+", metavar="ID", help="run only these run ids (or AP labels)")
    r.set_defaults(func=run_cmd)
    d = es.add_parser("render", help="render tables from their runs (every spec in experiments/ by default)")
    d.add_argument("specs", nargs="*", metavar="SPEC", help="specs to render (default: experiments/*.json)")
    d.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 when a committed table, or the README's block, differs from what "
                        "the runs give, or a run behind a table is missing or unfinished")
    d.add_argument("--readme", default=None, help="README whose headline blocks to fill (default: README.md)")
    d.set_defaults(func=render_cmd)
    e.set_defaults(func=needs_subcommand(e))


def _specs(paths: list[str]):
    from sbgrasp.cli_support import UserError
    from sbgrasp.experiments.spec import load_spec, specs_dir

    if not paths:
        folder = specs_dir()
        paths = sorted(str(p) for p in folder.glob("*.json"))
        if not paths:
            raise UserError(f"no experiment specs in {folder}")
    return [load_spec(p) for p in paths]


def run_cmd(args) -> int:
    from sbgrasp.experiments.render import check_run, render, write
    from sbgrasp.trials.runner import RunOptions, run_trials

    spec = _specs([args.spec])[0]
    only = set(args.only or [])
    for run in spec.runs:
        if only and run.id not in only:
            continue
        _, problems = check_run(spec, run)
        if not problems:
            print(f"[experiments] {run.id}: complete", file=sys.stderr)
            continue
        out = spec.run_dir(run)
        resume = (out / "config.json").is_file()
        print(f"[experiments] {run.id}: {'resuming' if resume else 'running'} {run.protocol} x {run.detector}",
              file=sys.stderr)
        run_trials(run.protocol_object(), run.detector,
                   RunOptions(out_dir=str(out), workers=args.workers, resume=resume, report=False,
                              detector_kwargs=run.detector_kwargs))
    if spec.ap is not None:
        for label, det in spec.ap.models.items():
            if (not only or label in only) and not spec.ap_report(label).is_file():
                run_ap(spec, label, det)
    rendered = render(spec)
    for path in write(spec, rendered):
        print(f"[experiments] wrote {path}", file=sys.stderr)
    for p in rendered.problems:
        print(f"[experiments] incomplete: {p}", file=sys.stderr)
    return 0


def run_ap(spec, label: str, detector: str) -> Path:
    """Predict and score one AP model on the spec's dataset (generated first if missing) and write
    its report (per-frame rows, per split, overall) to ``results_dir/ap/<label>.json``."""
    from sbgrasp.data.generate import generate_dataset
    from sbgrasp.data.presets import preset
    from sbgrasp.evaluation.predict import load_for_evaluation, predict_and_evaluate
    from sbgrasp.trials.results import atomic_write_text
    from sbgrasp.trials.runner import source_state
    import datetime as _dt

    started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    source = {**(source_state() or {"commit": None, "dirty": None}), "started": started}
    data = spec.root / spec.ap.data_dir
    cfg = preset(spec.ap.dataset)
    print(f"[experiments] AP dataset {cfg.name} -> {data}", file=sys.stderr)
    manifest = generate_dataset(cfg, data, workers=2, progress=True)
    grasps = data.parent / f"{data.name}_grasps" / label
    rep = predict_and_evaluate(load_for_evaluation(detector), data, grasps, progress=True)
    keep = {"detector": detector, "dataset": cfg.name, "dataset_hash": manifest.get("config_hash"),
            "splits": rep.get("splits"), "overall": rep.get("overall"), "per_frame": rep.get("per_frame"),
            "seconds_per_frame": (rep.get("predict") or {}).get("seconds_per_frame"), "source": source}
    path = spec.ap_report(label)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(keep, indent=1, sort_keys=True) + "\n")
    return path


def render_cmd(args) -> int:
    from sbgrasp.experiments.render import (
        CALIBRATION,
        THROUGHPUT,
        render,
        render_calibration,
        render_throughput,
        splice_headline,
        stale_files,
        write,
    )
    from sbgrasp.paths import repository_root

    specs = _specs(args.specs)
    readme = Path(args.readme) if args.readme else repository_root() / "README.md"
    text = readme.read_text(encoding="utf-8") if readme.is_file() else None
    new_text = text
    bad = []
    for spec in specs:
        rendered = render(spec, plots=not args.check)
        if new_text is not None and rendered.headline:
            new_text = splice_headline(new_text, spec.name, rendered.headline)
        if args.check:
            stale = stale_files(spec, rendered)
            bad += [f"{s} differs from what its runs give" for s in stale]
            bad += [f"{spec.name}: {p}" for p in rendered.problems]
        else:
            for path in write(spec, rendered):
                print(f"wrote {path}")
            for p in rendered.problems:
                print(f"incomplete: {p}", file=sys.stderr)
    for name, source, renderer in (("calibration", CALIBRATION, render_calibration),
                                   ("throughput", THROUGHPUT, render_throughput)):
        source = repository_root() / source
        if not source.is_file():
            continue
        md = renderer(source)
        table = source.parent / "table.md"
        if new_text is not None:
            new_text = splice_headline(new_text, name, md)
        if args.check:
            if not table.is_file() or table.read_text(encoding="utf-8") != md:
                bad.append(f"{table.relative_to(repository_root())} differs from {source.name}")
        else:
            table.write_text(md, encoding="utf-8")
            print(f"wrote {table}")
    if args.check:
        if text is not None and new_text != text:
            bad.append(f"{readme.name}: a results block differs from its table")
        for b in bad:
            print(f"sbgrasp: experiments: {b}", file=sys.stderr)
        if bad:
            print("run `sbgrasp experiments render` and commit the result", file=sys.stderr)
            return 1
        print(f"{len(specs)} table(s) match their runs")
        return 0
    if text is not None and new_text != text:
        readme.write_text(new_text, encoding="utf-8")
        print(f"updated the results blocks of {readme}")
    return 0

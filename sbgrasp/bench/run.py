"""Run a suite: every quality entry through the trial runner, the speed probes, and write figures."""

from __future__ import annotations

import datetime as _dt
import json
import subprocess
from pathlib import Path

from sbgrasp.bench.suite import Suite
from sbgrasp.trials.protocol import Protocol, builtin_protocol


def git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parents[2]).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def _protocol(entry) -> Protocol:
    p = Path(entry.protocol)
    if p.suffix == ".json" and p.is_file():
        proto = Protocol.load(p)
    else:  # a shipped protocol by name (a clone's benchmarks/protocols, a wheel's copy); unknown: ProtocolError
        proto = builtin_protocol(entry.protocol)
    if entry.scenes:
        proto = proto.with_overrides(scenes=entry.scenes)
    return proto


def quality_figures(run_dir: Path) -> dict:
    """SR (and SCR) with the per-trial records the check pairs on."""
    from sbgrasp.trials.results import load_run
    from sbgrasp.trials.summary import summarize

    run = load_run(run_dir)
    s = summarize(run)
    per_trial = []
    for t in sorted(run.trials, key=lambda t: t["trial"]):
        if t.get("status") != "done":
            continue
        per_trial.append({"trial": t["trial"], "seed": t["seed"], "attempts": t["attempts"],
                          "successes": t["successes"], "placed": t["objects_placed"], "removed": t["objects_removed"]})
    out = {"kind": s["kind"], "sr": s["sr"], "attempts": s["attempts"], "successes": s["successes"],
           "trials_errored": s.get("trials_errored", 0), "per_trial": per_trial}
    if s["kind"] == "clutter":
        out.update(scr=s.get("scr"), objects_placed=s.get("objects_placed"), objects_removed=s.get("objects_removed"))
    return out


def ap_figures(suite: Suite, out: Path, progress: bool = True) -> dict:
    """AP of each AP entry on the test frames of the suite's dataset preset (generated into OUT/ap_data).

    Per entry: the overall AP / AP_S / AP_M / AP_L and ``per_frame`` (the paired unit of the check).
    """
    from sbgrasp.data.generate import generate_dataset
    from sbgrasp.data.presets import preset
    from sbgrasp.evaluation.predict import load_for_evaluation, predict_and_evaluate

    cfg = preset(suite.ap_dataset)
    data = out / "ap_data"
    if progress:
        print(f"[bench] AP dataset {cfg.name} -> {data}", flush=True)
    manifest = generate_dataset(cfg, data, workers=1, progress=False, log=lambda m: None)
    result = {}
    for entry in suite.ap:
        if progress:
            print(f"[bench] {entry.id}: AP of {entry.detector}", flush=True)
        gdir = out / "ap" / entry.id
        rep = predict_and_evaluate(load_for_evaluation(entry.detector, **entry.detector_kwargs), data, gdir,
                                   progress)
        ov = rep["overall"]
        result[entry.id] = {
            "detector": entry.detector, "dataset": cfg.name, "dataset_hash": manifest["config_hash"],
            "AP": ov["standard"]["AP"], **{k: ov["scale"][k] for k in ("AP_S", "AP_M", "AP_L")},
            "frames": len(rep["per_frame"]), "seconds_per_frame": rep["predict"]["seconds_per_frame"],
            "per_frame": rep["per_frame"],
        }
    return result


def _probes_portably(run_probes, names: list, detectors: list) -> dict:
    """The speed probes, in a spawned process with the portable floating point where this one's
    NumPy uses AVX-512 (sbgrasp.core.numerics), so that they time the kernels the trials use.
    (Measured on an AVX-512 EPYC: AVX-512 ``np.sort`` is 1.6x faster than the AVX2 one, so the
    reference workload, half sorting, shifts with the kernels as well as with the CPU.)"""
    from sbgrasp.core.numerics import needs_portable_child, portable_spawn_pool

    if not needs_portable_child():
        return run_probes(names, detectors)
    with portable_spawn_pool(1) as pool:
        return pool.apply(run_probes, (names, detectors))


def run_suite(suite: Suite, out_dir: str | Path, progress: bool = True) -> dict:
    from sbgrasp.bench.probes import run_probes
    from sbgrasp.trials.runner import RunOptions, run_trials

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures: dict = {"suite": suite.name, "commit": git_commit(),
                     "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                     "quality": {}, "settings": {}}
    for entry in suite.quality:
        proto = _protocol(entry)
        run_dir = out / "runs" / entry.id
        if progress:
            print(f"[bench] {entry.id}: {proto.name} x {entry.detector}", flush=True)
        run_trials(proto, entry.detector, RunOptions(out_dir=str(run_dir), limit=entry.trials, workers=suite.workers,
                                                     detector_kwargs=entry.detector_kwargs, progress=progress,
                                                     resume=(run_dir / "config.json").exists()))
        figures["quality"][entry.id] = {"protocol": proto.name, "detector": entry.detector, **quality_figures(run_dir)}
        cfg = json.loads((run_dir / "config.json").read_text())
        figures["settings"][entry.id] = {"protocol": cfg["protocol"], "env": cfg["env"]}
    if suite.ap:
        figures["ap"] = ap_figures(suite, out, progress)
    if suite.probes or suite.detector_probes:
        if progress:
            print("[bench] speed probes", flush=True)
        sp = _probes_portably(run_probes, list(suite.probes), list(suite.detector_probes))
        figures["speed"] = {"reference_s": sp["reference_s"],
                            "probes": {k: {"seconds": v, "ratio": v / sp["reference_s"]} for k, v in sp["probes_s"].items()}}
    (out / "figures.json").write_text(json.dumps(figures, indent=1))
    return figures

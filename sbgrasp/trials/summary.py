"""Summary figures of one run (SR, SCR, intervals, per outcome / object / scale class, timing).

Everything is computed from the records of finished trials, in trial-index
order, so the figures do not depend on the order rows were written (parallel
workers finish trials out of order). Trials with status "error" are excluded
from every attempt- and object-based figure and counted in ``trials_errored``.

SR = successful attempts / attempts (pooled). For clutter, SCR = objects
removed / objects placed, pooled over scenes. Their ``*_ci95`` is the Wilson
interval on the pooled counts, which treats attempts / objects as independent;
within a scene they are not, so clutter summaries also give the per-scene mean
(``scr_scene_mean``) and a scene-level bootstrap interval (``*_ci95_scene_bootstrap``).
"""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path

from sbgrasp.trials.results import (
    OUTCOMES,
    SCALE_CLASSES,
    SUMMARY_FILE,
    RunData,
    atomic_write_text,
    json_safe,
    load_run,
)
from sbgrasp.trials.stats import bootstrap_ratio_ci, wilson_interval

TIMING_PHASES = ("detect", "render", "ik", "motion", "grip", "lift", "physics")
BOOTSTRAP_SEED = 0
BOOTSTRAP_N = 10000
MAX_LISTED_ERRORS = 20


def _rate(k: int, n: int) -> float | None:
    return k / n if n else None


def _rate_block(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"attempts": n, "successes": k, "sr": _rate(k, n), "sr_ci95": [lo, hi]}


def _num(x, default: float = 0.0) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return default
    return v if v == v else default  # NaN -> default


def done_trials(run: RunData) -> list[dict]:
    """Finished trials with status "done", sorted by trial index."""
    return sorted((t for t in run.trials if t.get("status") == "done"), key=lambda t: t["trial"])


def trial_units(run: RunData) -> list[dict]:
    """Per done trial (scene): the numbers paired comparisons need, sorted by trial index.

    Each entry: trial, seed, attempts, successes, first_success (bool: attempt 0
    succeeded; False when the trial had no attempts), objects_placed, objects_removed.
    Counts come from the attempt rows (not the trial row's own counters), so SR is
    consistent with the summary; objects come from the trial row.
    """
    by_trial = run.attempts_by_trial()
    units = []
    for t in done_trials(run):
        atts = sorted(by_trial.get(t["trial"], []), key=lambda a: int(a["attempt"]))
        placed = t.get("objects_placed")
        if placed is None:
            placed = len(t.get("objects") or [])
        removed = t.get("objects_removed")
        if removed is None:
            removed = len(t.get("removed") or [])
        units.append({
            "trial": int(t["trial"]),
            "seed": t.get("seed"),
            "attempts": len(atts),
            "successes": sum(1 for a in atts if a.get("success")),
            "first_success": bool(atts and atts[0].get("success")),
            "objects_placed": int(placed),
            "objects_removed": int(removed),
        })
    return units


def summarize(run: RunData | str | os.PathLike) -> dict:
    """All summary figures of a loaded run, as a JSON-ready dict (see the module docstring).

    Keys: protocol, kind, detector, run_dir, started, sbgrasp_version, trials (done),
    trials_finished, trials_errored, errors, retries, leftover_attempts, attempts,
    successes, sr, sr_ci95, [first_attempt_sr, first_attempt_sr_ci95 (isolated)],
    [objects_placed, objects_removed, scr, scr_ci95, scr_scene_mean, scenes_cleared,
    sr_ci95_scene_bootstrap, scr_ci95_scene_bootstrap (clutter)], per_outcome,
    per_object, per_scale_class, [per_pose], attempts_without_target, timing.
    Rates are None where the denominator is 0. ``run`` may also be a run directory.
    """
    if not isinstance(run, RunData):
        run = load_run(run)
    kind = run.kind
    done = done_trials(run)
    errored = sorted((t for t in run.trials if t.get("status") != "done"), key=lambda t: t["trial"])
    done_ids = {t["trial"] for t in done}
    attempts = [a for a in run.attempts if a["trial"] in done_ids]
    attempts.sort(key=lambda a: (a["trial"], int(a["attempt"])))
    units = trial_units(run)

    n_att = len(attempts)
    n_succ = sum(1 for a in attempts if a.get("success"))
    out: dict = {
        "protocol": run.protocol_name,
        "kind": kind,
        "detector": run.detector_name,
        "run_dir": str(run.run_dir),
        "started": run.config.get("started"),
        "sbgrasp_version": run.config.get("sbgrasp_version"),
        "trials": len(done),
        "trials_finished": len(run.trials),
        "trials_errored": len(errored),
        "errors": [{"trial": t["trial"], "seed": t.get("seed"), "error": t.get("error")}
                   for t in errored[:MAX_LISTED_ERRORS]],
        "retries": int(sum(_num(t.get("retries")) for t in run.trials)),
        "leftover_attempts": run.leftovers,
        "attempts_in_errored_trials": sum(1 for a in run.attempts if a["trial"] not in done_ids),
        "attempts": n_att,
        "successes": n_succ,
        "sr": _rate(n_succ, n_att),
        "sr_ci95": list(wilson_interval(n_succ, n_att)),
    }

    if kind == "isolated":
        k_first = sum(1 for u in units if u["first_success"])
        out["first_attempt_sr"] = _rate(k_first, len(units))
        out["first_attempt_sr_ci95"] = list(wilson_interval(k_first, len(units)))
        out["first_attempt_successes"] = k_first

    if kind == "clutter":
        placed = sum(u["objects_placed"] for u in units)
        removed = sum(u["objects_removed"] for u in units)
        out["objects_placed"] = placed
        out["objects_removed"] = removed
        out["scr"] = _rate(removed, placed)
        out["scr_ci95"] = list(wilson_interval(min(removed, placed), placed))
        per_scene = [u["objects_removed"] / u["objects_placed"] for u in units if u["objects_placed"] > 0]
        out["scr_scene_mean"] = sum(per_scene) / len(per_scene) if per_scene else None
        out["scenes_cleared"] = sum(1 for u in units if u["objects_placed"] > 0 and u["objects_removed"] >= u["objects_placed"])
        out["sr_ci95_scene_bootstrap"] = _cluster_ci([u["successes"] for u in units], [u["attempts"] for u in units])
        out["scr_ci95_scene_bootstrap"] = _cluster_ci([u["objects_removed"] for u in units],
                                                      [u["objects_placed"] for u in units])

    counts = Counter(str(a.get("outcome")) for a in attempts)
    per_outcome = {o: counts.get(o, 0) for o in OUTCOMES}
    for o in sorted(set(counts) - set(OUTCOMES)):
        per_outcome[o] = counts[o]
    out["per_outcome"] = per_outcome

    obj_n: Counter = Counter()
    obj_k: Counter = Counter()
    obj_cls: dict[str, str | None] = {}
    cls_n: Counter = Counter()
    cls_k: Counter = Counter()
    no_target = 0
    for a in attempts:
        name = a.get("target_object")
        ok = bool(a.get("success"))
        if name is None:
            no_target += 1
        else:
            obj_n[name] += 1
            obj_k[name] += ok
            if a.get("scale_class") is not None:
                obj_cls.setdefault(name, a.get("scale_class"))
        cls = a.get("scale_class")
        if cls is not None:
            cls_n[cls] += 1
            cls_k[cls] += ok
    out["per_object"] = {
        name: {**_rate_block(obj_k[name], obj_n[name]), "scale_class": obj_cls.get(name)}
        for name in sorted(obj_n)
    }
    class_order = [c for c in SCALE_CLASSES if c in cls_n] + sorted(set(cls_n) - set(SCALE_CLASSES))
    out["per_scale_class"] = {c: _rate_block(cls_k[c], cls_n[c]) for c in class_order}
    out["attempts_without_target"] = no_target

    poses = [t.get("pose_index") for t in done]
    if any(p is not None for p in poses):
        by_trial = {u["trial"]: u for u in units}
        per_pose: dict = {}
        for t in done:
            p = t.get("pose_index")
            key = "none" if p is None else str(p)
            d = per_pose.setdefault(key, {"trials": 0, "attempts": 0, "successes": 0})
            u = by_trial[t["trial"]]
            d["trials"] += 1
            d["attempts"] += u["attempts"]
            d["successes"] += u["successes"]
        for d in per_pose.values():
            d["sr"] = _rate(d["successes"], d["attempts"])
        out["per_pose"] = {k: per_pose[k] for k in sorted(per_pose, key=lambda s: (not s.isdigit(), int(s) if s.isdigit() else 0, s))}

    out["disturbance"] = _disturbance(attempts)
    attribution = _attribution(attempts)
    if attribution is not None:
        out["failure_attribution"] = attribution
    rehearsals = [a["detector_stats"]["rehearsals"] for a in attempts
                  if isinstance(a.get("detector_stats"), dict) and "rehearsals" in a["detector_stats"]]
    if rehearsals:
        out["rehearsals"] = {"total": int(sum(rehearsals)), "mean_per_attempt": sum(rehearsals) / len(rehearsals),
                             "max_per_attempt": int(max(rehearsals))}
    ends = Counter(t.get("end_reason") for t in done if t.get("end_reason"))
    if ends:
        out["end_reasons"] = dict(sorted(ends.items()))
    out["skipped_repeats"] = int(sum(_num(a.get("skipped_repeats")) for a in attempts))
    out["timing"] = _timing(attempts, done)
    return json_safe(out)


DISTURBANCE_MOVED_M = 0.01


def _disturbance(attempts: list[dict]) -> dict:
    """How attempts disturb what they do not lift (rows from runs before this was recorded count as unknown)."""
    known = [a for a in attempts if "max_disturbance_m" in a and a.get("grasp") is not None]
    fallen = sum(len(a.get("fallen") or []) for a in attempts)
    if not known:
        return {"attempts_measured": 0, "objects_fallen": fallen}
    moved = [a for a in known if _num(a.get("max_disturbance_m")) > DISTURBANCE_MOVED_M]
    return {
        "attempts_measured": len(known),
        "attempts_moving_others": len(moved),
        "moving_others_rate": len(moved) / len(known),
        "moved_threshold_m": DISTURBANCE_MOVED_M,
        "mean_max_disturbance_m": sum(_num(a.get("max_disturbance_m")) for a in known) / len(known),
        "objects_moved": int(sum(_num(a.get("objects_moved")) for a in known)),
        "objects_fallen": fallen,
    }


def _attribution(attempts: list[dict]) -> dict | None:
    """Failures split by whether the physics oracle found a succeeding grasp on the same state,
    overall and per outcome code (None when the run did not attribute failures)."""
    rows = [a for a in attempts if not a.get("success") and a.get("attribution") in ("detector", "cell")]
    if not rows:
        return None
    per_outcome: dict = {}
    for a in rows:
        d = per_outcome.setdefault(str(a.get("outcome")), {"detector": 0, "cell": 0})
        d[a["attribution"]] += 1
    return {
        "failures_attributed": len(rows),
        "detector": sum(1 for a in rows if a["attribution"] == "detector"),
        "cell": sum(1 for a in rows if a["attribution"] == "cell"),
        "per_outcome": dict(sorted(per_outcome.items())),
        "rehearsals": int(sum(_num(a.get("attribution_rehearsals")) for a in rows)),
    }


def _cluster_ci(num: list, den: list) -> list | None:
    if not num or sum(den) == 0:
        return None
    _, lo, hi = bootstrap_ratio_ci(num, den, n_boot=BOOTSTRAP_N, seed=BOOTSTRAP_SEED)
    return [lo, hi]


def _timing(attempts: list[dict], done: list[dict]) -> dict:
    """Mean wall seconds per attempt in each phase (a phase missing from an attempt counts 0),
    each phase's share of the summed phase time, and throughput from the trials' wall_s."""
    phases: list[str] = list(TIMING_PHASES)
    for a in attempts:
        for k in (a.get("timings_s") or {}):
            if k not in phases:
                phases.append(k)
    totals = {p: 0.0 for p in phases}
    for a in attempts:
        t = a.get("timings_s") or {}
        for p in phases:
            totals[p] += _num(t.get(p))
    n = len(attempts)
    grand = sum(totals.values())
    wall = sum(_num(t.get("wall_s")) for t in done)
    sim = sum(_num(a.get("sim_time_s")) for a in attempts)
    with_phases = [a["sim_phases_s"] for a in attempts if isinstance(a.get("sim_phases_s"), dict)]
    sim_phases: dict[str, float] = {}
    for ph in with_phases:
        for k, v in ph.items():
            sim_phases[k] = sim_phases.get(k, 0.0) + _num(v)
    return {
        "mean_s": {p: (totals[p] / n if n else None) for p in phases},
        "total_s": totals,
        "share": {p: (totals[p] / grand if grand > 0 else None) for p in phases},
        "mean_attempt_s": grand / n if n else None,
        "mean_sim_time_s": sim / n if n else None,
        # simulated seconds per phase, over the executed attempts that record them (no_grasp: none)
        "mean_sim_phases_s": ({k: v / len(with_phases) for k, v in sim_phases.items()} if with_phases else None),
        "wall_s_total": wall,
        "mean_trial_wall_s": wall / len(done) if done else None,
        "trials_per_minute": 60.0 * len(done) / wall if wall > 0 else None,
        "attempts_per_minute": 60.0 * n / wall if wall > 0 else None,
    }


def write_summary(run_dir: str | os.PathLike, run: RunData | None = None) -> dict:
    """Load the run (unless given), summarise it and write ``summary.json`` atomically; returns the summary."""
    run = run if run is not None else load_run(run_dir)
    summary = summarize(run)
    text = json.dumps(summary, indent=2, allow_nan=False) + "\n"
    atomic_write_text(Path(run_dir) / SUMMARY_FILE, text)
    return summary

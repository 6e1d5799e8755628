"""Robustness sweeps: the success rate of detectors as one realism factor goes from off to harsh.

A sweep runs, for each factor, detector and level, an ordinary trial run (the runner of
``sbgrasp trials``, :func:`sbgrasp.trials.runner.run_trials`, resumable like it) whose realism is
the ``harsh`` values of that one factor (:data:`sbgrasp.sim.realism.HARSH`), every other factor
off, scaled by the level (:meth:`~sbgrasp.sim.realism.RealismConfig.with_level`). Every run uses
the same protocol and seed, so trial i has the same scene in every run; the realism draws are unit
variates of the trial seed times the level, so the runs are paired across levels and detectors.

Level 0 of every factor is the ideal cell (nothing drawn, no simulator setting touched), so it is
run once per detector and shared by the factors. The layout under the sweep directory::

    sweep_config.json                  the plan: kind, protocol, detectors, factors, levels, trials
    ideal/<detector>/                  level 0 of every factor (realism "ideal")
    <factor>/<detector>/level_<x>/     level x > 0 of one factor
    sweep.json, report.md, plots/<factor>.png

``<detector>`` is the detector spec with every character but letters, digits, ``.``, ``_`` and
``-`` replaced by ``_`` (``full+obs`` -> ``full_obs``; a name two specs share gets a hash of the
spec); each run's ``config.json`` keeps the spec itself (``detector.name``). ``<x>`` is the level
with at most 6 decimals (``level_0.25``, ``level_1``).

:func:`build_sweep` makes ``sweep.json`` from whatever runs are finished and says what is
missing: per detector and level the success rate with its 95 % interval (isolated: trial
success, Wilson; clutter: pooled SR, scenes resampled, and SCR), the paired test against level 0
of the same detector (isolated: mid-p McNemar on the trial pairs; clutter: the paired scene-swap
permutation test of SR and SCR; p-values also Holm-adjusted over the levels of one factor and
detector) and the level at which the SR falls below 80 % (linear interpolation between the two
levels around the first crossing; "not reached" when no level run is below it).

Levels: 0 must be among them (the paired tests compare against it), at least two, none negative.
``camera``, ``execution`` and ``stereo`` scale past harsh (their settings are standard deviations
and window sizes: a level of 2 is twice the harsh value), up to :data:`MAX_LEVEL`; ``objects``
and ``gripper`` do not (above 1 the friction would leave the cited ranges, below 0.01 for metal,
and the pads would be softer than PyBullet's contact can hold at the 80 N grip), so their levels
stop at 1.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

PLAN_FILE = "sweep_config.json"
SWEEP_FILE = "sweep.json"
REPORT_FILE = "report.md"
PLOTS_DIR = "plots"
IDEAL_DIR = "ideal"
#: the levels of a sweep when none are given (at least five, 0 to the harsh values)
DEFAULT_LEVELS = (0.0, 0.25, 0.5, 0.75, 1.0)
#: the success rate whose crossing the sweep reports (the level where a detector falls below it)
SR_THRESHOLD = 0.8
#: the highest level of each factor: 1 (the harsh values) where scaling further leaves the range
#: the model holds for (objects: friction below the cited ranges; gripper: softer pads than
#: PyBullet's contacts hold), else twice harsh (a larger level is more likely a typo, 25 for 0.25)
MAX_LEVEL = {"camera": 2.0, "stereo": 2.0, "execution": 2.0, "objects": 1.0, "gripper": 1.0}
LEVEL_DECIMALS = 6
PLAN_VERSION = 1
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")
_MAX_NAME = 48


class SweepError(ValueError):
    """A sweep that cannot be planned, resumed or read (the message says what and how to fix it)."""


# --------------------------------------------------------------------------- names


def detector_dirname(spec: str, taken: set | None = None) -> str:
    """A folder name for a detector spec: letters, digits, ``.``, ``_`` and ``-`` kept, every other
    run of characters ``_`` (``full+obs`` -> ``full_obs``, ``full@runs/a.pt`` -> ``full_runs_a.pt``);
    cut to 48 characters; a name in ``taken`` (another spec's) or cut gets 8 hex digits of the
    spec's sha1."""
    name = _SAFE.sub("_", str(spec)).strip("._") or "detector"
    digest = hashlib.sha1(str(spec).encode("utf-8")).hexdigest()[:8]
    if len(name) > _MAX_NAME:
        name = f"{name[:_MAX_NAME - 9].rstrip('._')}-{digest}"
    if taken is not None and name in taken:
        name = f"{name}-{digest}"
    return name


def level_name(level: float) -> str:
    """``level_0``, ``level_0.25``, ``level_1``: the level with at most 6 decimals."""
    text = f"{float(level):.{LEVEL_DECIMALS}f}".rstrip("0").rstrip(".")
    return f"level_{text or '0'}"


def _fmt_level(level: float) -> str:
    return level_name(level)[len("level_"):]


# --------------------------------------------------------------------------- the plan


@dataclass
class SweepPlan:
    """What a sweep runs: ``kind``, the protocol (``protocol``: its dict, with ``realism`` "ideal"
    and the ``--scenes`` override applied; ``realism_given``: what its realism field was),
    ``detectors`` (``[{"spec": ..., "dir": ...}]``), ``factors``, ``levels`` (sorted, 0 first),
    ``limit`` (the first N trials, None: all) and the harsh values of each factor at level 1."""

    kind: str
    protocol: dict
    detectors: list
    factors: list
    levels: list
    limit: int | None = None
    realism_given: object = "ideal"
    harsh: dict = field(default_factory=dict)
    version: int = PLAN_VERSION

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SweepPlan":
        if not isinstance(d, dict):
            raise SweepError(f"{PLAN_FILE}: expected a JSON object")
        known = {f.name for f in dataclasses.fields(cls)}
        missing = [k for k in ("kind", "protocol", "detectors", "factors", "levels") if k not in d]
        if missing:
            raise SweepError(f"{PLAN_FILE}: missing {', '.join(missing)}")
        return cls(**{k: v for k, v in d.items() if k in known})

    @property
    def specs(self) -> list[str]:
        return [d["spec"] for d in self.detectors]

    def dir_of(self, spec: str) -> str:
        for d in self.detectors:
            if d["spec"] == spec:
                return d["dir"]
        raise KeyError(f"detector {spec!r} is not in the sweep")


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: ``factor`` (None: the shared level-0 run), detector ``spec``, ``level``,
    ``path`` (relative to the sweep directory) and the ``realism`` field of its protocol."""

    factor: str | None
    spec: str
    level: float
    path: str
    realism: object

    @property
    def label(self) -> str:
        if self.factor is None:
            return f"ideal (level 0 of every factor) / {self.spec}"
        return f"{self.factor} level {_fmt_level(self.level)} / {self.spec}"


def check_factors(factors) -> list[str]:
    """The factors, checked: known (``all``: every one), none twice, at least one."""
    from sbgrasp.sim.realism import FAMILIES

    factors = list(factors or [])
    if not factors:
        raise SweepError(f"no factor given; the factors are {', '.join(FAMILIES)} (or all)")
    if "all" in factors:
        if len(factors) > 1:
            raise SweepError("give --factor all alone, or a list of factors")
        return list(FAMILIES)
    for f in factors:
        if f not in FAMILIES:
            raise SweepError(f"unknown realism factor {f!r}; the factors are {', '.join(FAMILIES)} (or all)")
    twice = sorted({f for f in factors if factors.count(f) > 1})
    if twice:
        raise SweepError(f"factor(s) given twice: {', '.join(twice)}")
    return factors


def check_levels(levels, factors) -> list[float]:
    """The levels, checked and sorted: numbers, 0 among them, at least two, none negative, none
    above the :data:`MAX_LEVEL` of a swept factor, none the same to 6 decimals as another."""
    if levels is None:
        levels = DEFAULT_LEVELS
    out = []
    for x in levels:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
            raise SweepError(f"a level must be a finite number, got {x!r}")
        if x < 0:
            raise SweepError(f"level {x:g} is below 0; levels run from 0 (the factor off) to 1 (its harsh values)")
        out.append(float(x))
    if len(out) < 2:
        given = " ".join(f"{x:g}" for x in out) or "none"
        raise SweepError(f"a sweep needs at least two levels, 0 and others (default "
                         f"{' '.join(f'{x:g}' for x in DEFAULT_LEVELS)}); got {given}")
    names: dict = {}
    for x in out:
        name = level_name(x)
        if name in names:
            raise SweepError(f"levels {names[name]:g} and {x:g} are the same to {LEVEL_DECIMALS} decimals "
                             f"({name}); give each level once")
        names[name] = x
    if level_name(0.0) not in names:
        raise SweepError("the levels must include 0: the paired tests compare every level with level 0 "
                         "(the factor off)")
    top = max(out)
    for f in factors:
        cap = MAX_LEVEL[f]
        if top > cap:
            why = ("above 1 its friction would leave the cited ranges" if f == "objects" else
                   "above 1 its pads would be softer than PyBullet's contacts hold at the grip force"
                   if f == "gripper" else f"levels stop at {cap:g} (twice the harsh values)")
            raise SweepError(f"level {top:g} is too high for factor {f!r}: its levels run from 0 to {cap:g} "
                             f"({cap:g}: {'its harsh values' if cap == 1 else 'twice its harsh values'}; {why})")
    return sorted(out)


def check_detectors(detectors, *, load: bool = True) -> list[str]:
    """The detector specs, checked: at least one, none twice; a spec that is not a shipped name
    (``NAME@WEIGHTS``, ``module:callable``, a typo, ...) is loaded once here (``load``), so it
    fails before any run."""
    specs = list(detectors or [])
    if not specs:
        raise SweepError("no detector given; name one or more (e.g. --detector antipodal oracle)")
    for s in specs:
        if not isinstance(s, str) or not s.strip():
            raise SweepError(f"a detector spec must be a non-empty string, got {s!r}")
    twice = sorted({s for s in specs if specs.count(s) > 1})
    if twice:
        raise SweepError(f"detector(s) given twice: {', '.join(twice)}")
    if load:
        from sbgrasp.detectors.registry import BUILTIN_DETECTORS, LEARNED_DETECTORS, load_detector

        for s in specs:
            if s not in BUILTIN_DETECTORS and s not in LEARNED_DETECTORS:
                det = load_detector(s)   # DetectorSpecError (a ValueError) for a spec it cannot use
                inner = getattr(det, "inner", det)
                if hasattr(inner, "close"):
                    inner.close()
    return specs


def point_realism(factor: str | None, level: float):
    """The protocol ``realism`` field of one sweep point: ``"ideal"`` at level 0, else the harsh
    values of ``factor`` on the ideal profile (every other factor off) at ``level``."""
    if factor is None or float(level) == 0.0:
        return "ideal"
    from sbgrasp.sim.realism import HARSH

    return {"profile": "ideal", "level": float(level), factor: HARSH.to_dict()[factor]}


def make_plan(kind: str, protocol, detectors, factors, levels=None, limit: int | None = None, *,
              load_detectors: bool = True) -> SweepPlan:
    """A checked :class:`SweepPlan` (``protocol``: a :class:`~sbgrasp.trials.protocol.Protocol`
    of ``kind``, overrides applied)."""
    from sbgrasp.sim.realism import HARSH

    if protocol.kind != kind:
        raise SweepError(f"protocol {protocol.name} is of kind {protocol.kind!r}, not {kind!r}")
    factors = check_factors(factors)
    levels = check_levels(levels, factors)
    specs = check_detectors(detectors, load=load_detectors)
    if limit is not None and (isinstance(limit, bool) or int(limit) != limit or limit < 1):
        raise SweepError(f"the trial limit must be a positive integer, got {limit!r}")
    taken: set = set()
    dets = []
    for s in specs:
        name = detector_dirname(s, taken)
        taken.add(name)
        dets.append({"spec": s, "dir": name})
    base = protocol.with_overrides(realism="ideal")
    harsh = HARSH.to_dict()
    return SweepPlan(kind=kind, protocol=base.to_dict(), detectors=dets, factors=factors, levels=levels,
                     limit=None if limit is None else int(limit), realism_given=protocol.realism,
                     harsh={f: harsh[f] for f in factors})


def merge_plans(old: SweepPlan, new: SweepPlan) -> SweepPlan:
    """The plan of a resumed sweep: the same kind and protocol; the detectors, factors and levels
    of both (the old ones first); a trial limit at least the old one."""
    if old.kind != new.kind:
        raise SweepError(f"the sweep is of kind {old.kind!r}, not {new.kind!r}")
    if old.protocol != new.protocol:
        from sbgrasp.trials.compare import dict_differences

        diffs = ", ".join(k for k, _, _ in dict_differences(old.protocol, new.protocol, "protocol")[:6])
        raise SweepError(f"cannot resume: the sweep was run on another protocol (differs in {diffs}); "
                         "give the same --protocol and --scenes, or choose another --out")
    if any(old.harsh.get(f) != v for f, v in new.harsh.items() if f in old.harsh):
        raise SweepError("cannot resume: the harsh values of a factor changed since the sweep started "
                         "(runs under other values are not compared); choose another --out")
    old_n = math.inf if old.limit is None else old.limit
    new_n = math.inf if new.limit is None else new.limit
    if new_n < old_n:
        raise SweepError(f"cannot resume with fewer trials ({new.limit}) than the sweep has "
                         f"({'all' if old.limit is None else old.limit}); give --trials "
                         f"{'' if old.limit is None else old.limit} or more (a larger --trials extends every run)")
    dets = [dict(d) for d in old.detectors]
    taken = {d["dir"] for d in dets}
    for d in new.detectors:
        if d["spec"] not in old.specs:
            name = detector_dirname(d["spec"], taken)
            taken.add(name)
            dets.append({"spec": d["spec"], "dir": name})
    factors = list(old.factors) + [f for f in new.factors if f not in old.factors]
    names = {level_name(x) for x in old.levels}
    levels = sorted(list(old.levels) + [x for x in new.levels if level_name(x) not in names])
    check_levels(levels, factors)
    return dataclasses.replace(old, detectors=dets, factors=factors, levels=levels,
                               limit=None if new_n == math.inf else int(new_n),
                               harsh={**old.harsh, **new.harsh})


def sweep_runs(plan: SweepPlan) -> list[SweepRun]:
    """Every run of a plan, in the order a sweep runs them: the level-0 run of each detector, then
    per factor, level by level, each detector."""
    runs = [SweepRun(None, d["spec"], 0.0, f"{IDEAL_DIR}/{d['dir']}", "ideal") for d in plan.detectors]
    for f in plan.factors:
        for x in plan.levels:
            if level_name(x) == level_name(0.0):
                continue
            for d in plan.detectors:
                runs.append(SweepRun(f, d["spec"], float(x), f"{f}/{d['dir']}/{level_name(x)}", point_realism(f, x)))
    return runs


def run_protocol(plan: SweepPlan, run: SweepRun):
    """The :class:`~sbgrasp.trials.protocol.Protocol` one run of the sweep executes."""
    from sbgrasp.trials.protocol import Protocol

    return Protocol.from_dict({**plan.protocol, "realism": run.realism}, check_settings=False)


def load_plan(out: str | os.PathLike) -> SweepPlan:
    path = Path(out) / PLAN_FILE
    if not path.is_file():
        raise SweepError(f"{out}: no {PLAN_FILE}; not a sweep directory (start one with sbgrasp sweep)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SweepError(f"{path}: corrupt JSON ({exc})") from exc
    return SweepPlan.from_dict(data)


def write_plan(out: str | os.PathLike, plan: SweepPlan) -> Path:
    from sbgrasp.trials.results import atomic_write_text

    return atomic_write_text(Path(out) / PLAN_FILE, json.dumps(plan.to_dict(), indent=2, sort_keys=True) + "\n")


def check_sweep_dir(out: str | os.PathLike, resume: bool) -> bool:
    """The sweep directory can be used: not a file; holding no sweep unless resuming. Returns
    whether it holds a sweep (its plan). Creates nothing."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SweepError(f"sweep directory {out} is a file; choose another --out")
    if not out.is_dir():
        return False
    has_plan = (out / PLAN_FILE).is_file()
    used = has_plan or any((p / "config.json").is_file() or (p / "trials.jsonl").is_file()
                           for p in out.rglob("*") if p.is_dir())
    if used and not resume:
        raise SweepError(f"{out} already holds a sweep; pass --resume to continue it (or add detectors, "
                         "factors or levels to it), or choose another --out")
    if used and not has_plan:
        raise SweepError(f"{out} holds runs but no {PLAN_FILE}: not a sweep directory; choose another --out")
    if not os.access(out, os.W_OK | os.X_OK):
        raise SweepError(f"sweep directory {out} is not writable")
    return has_plan


# --------------------------------------------------------------------------- running


def run_sweep(plan: SweepPlan, out: str | os.PathLike, *, workers: int = 1, resume: bool = False,
              progress: bool = True, run_reports: bool = True, plots: bool = True, log=None) -> dict:
    """Run (or resume) every run of ``plan`` into ``out`` and write ``sweep.json``, ``report.md``
    and the plots (``plots``; ``run_reports``: each run's own report); returns the sweep dict
    (:func:`build_sweep`) with ``failed``: the runs that raised a :class:`RuntimeError` (a worker
    that could not start, ...), which the sweep went past (a resume runs them again). A run that
    is finished (every planned trial done) is not started again. Whatever stops the sweep (Ctrl-C,
    a user error, a crash), ``sweep.json`` is rebuilt from the runs finished so far before the
    exception goes on."""
    from sbgrasp.catalogue import load_catalogue
    from sbgrasp.trials.protocol import trial_list
    from sbgrasp.trials.results import finished_trials
    from sbgrasp.trials.runner import RunOptions, run_trials

    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    out = Path(out)
    had_plan = check_sweep_dir(out, resume)
    if had_plan:
        plan = merge_plans(load_plan(out), plan)
    runs = sweep_runs(plan)
    expected = {s.index for s in trial_list(run_protocol(plan, runs[0]), load_catalogue(), plan.limit)}
    if not expected:
        raise SweepError("the protocol yields no trials")
    out.mkdir(parents=True, exist_ok=True)
    write_plan(out, plan)
    failed: list = []
    try:
        for k, run in enumerate(runs, 1):
            run_dir = out / run.path
            head = f"sweep [{k}/{len(runs)}] {run.label}"
            if (run_dir / "trials.jsonl").is_file() and expected <= finished_trials(run_dir, include_errors=False):
                log(f"{head}: finished before")
                continue
            log(f"{head} -> {run_dir}")
            opts = RunOptions(out_dir=str(run_dir), limit=plan.limit, workers=workers, resume=True,
                              progress=progress, report=run_reports)
            try:
                summary = run_trials(run_protocol(plan, run), run.spec, opts)
            except RuntimeError as exc:   # the run failed (its trials so far are kept): go on
                reason = " ".join(str(exc).split()) or type(exc).__name__
                failed.append({"path": run.path, "error": reason})
                log(f"{head}: failed ({reason}); the sweep goes on, --resume runs it again")
                continue
            log(f"{head}: {_summary_line(summary, plan.kind)}")
    except BaseException:
        # Ctrl-C, a user error, a crash: the finished runs are on disk; sweep.json says so
        try:
            build_sweep(out, plan=plan, plots=plots)
        except Exception as exc:  # noqa: BLE001 - never hide the exception that stopped the sweep
            log(f"sbgrasp sweep: could not rebuild {out / SWEEP_FILE}: {exc}")
        raise
    result = build_sweep(out, plan=plan, plots=plots)
    result["failed"] = failed
    return result


def _summary_line(summary: dict, kind: str) -> str:
    if kind == "isolated" and summary.get("first_attempt_sr") is not None:
        k, n, sr = summary.get("first_attempt_successes"), summary.get("trials"), summary["first_attempt_sr"]
    else:
        k, n, sr = summary.get("successes"), summary.get("attempts"), summary.get("sr")
    line = "SR -" if sr is None else f"SR {100 * sr:.1f} % ({k}/{n})"
    if summary.get("trials_errored"):
        line += f", {summary['trials_errored']} trial(s) errored (--resume runs them again)"
    return line


# --------------------------------------------------------------------------- the sweep's figures


def _expected_trials(plan: SweepPlan) -> list[int]:
    from sbgrasp.catalogue import load_catalogue
    from sbgrasp.trials.protocol import Protocol, trial_list

    proto = Protocol.from_dict(plan.protocol, check_settings=False)
    return [s.index for s in trial_list(proto, load_catalogue(), plan.limit)]


def _load_point(out: Path, plan: SweepPlan, run: SweepRun, expected: list[int]) -> tuple[dict | None, str | None]:
    """(units by trial, problem): the done trials of a run among the planned ones, or why it
    cannot be used."""
    from sbgrasp.trials.protocol import Protocol
    from sbgrasp.trials.results import RunFormatError, load_run
    from sbgrasp.trials.summary import trial_units

    run_dir = out / run.path
    if not (run_dir / "config.json").is_file():
        return None, "not started"
    try:
        data = load_run(run_dir, warn=False)
    except RunFormatError as exc:
        return None, f"unreadable: {exc}"
    if data.detector_name != run.spec:
        return None, f"holds a run of detector {data.detector_name!r}, not {run.spec!r}"
    try:
        recorded = Protocol.from_dict(data.protocol, check_settings=False).to_dict()
    except ValueError as exc:
        return None, f"its protocol cannot be read ({exc})"
    if recorded != run_protocol(plan, run).to_dict():
        return None, "holds a run of another protocol or realism than the sweep's"
    want = set(expected)
    units = {u["trial"]: u for u in trial_units(data) if u["trial"] in want}
    seeds = {int(t["trial"]): t.get("seed") for t in data.trials}
    errored = sorted(int(t["trial"]) for t in data.trials if t.get("status") != "done" and t["trial"] in want)
    return {"units": units, "seeds": seeds, "errored": errored}, None


def _rate_figures(kind: str, units: list[dict]) -> dict:
    from sbgrasp.trials.stats import bootstrap_ratio_ci, wilson_interval
    from sbgrasp.trials.summary import BOOTSTRAP_N, BOOTSTRAP_SEED

    if not units:
        return {"sr": None, "ci95": None}
    if kind == "isolated":
        k = sum(1 for u in units if u["first_success"])
        n = len(units)
        return {"sr": k / n, "ci95": list(wilson_interval(k, n)), "successes": k, "n": n,
                "interval": "Wilson"}
    succ = [u["successes"] for u in units]
    att = [u["attempts"] for u in units]
    removed = [u["objects_removed"] for u in units]
    placed = [u["objects_placed"] for u in units]
    out: dict = {"successes": sum(succ), "attempts": sum(att), "objects_removed": sum(removed),
                 "objects_placed": sum(placed)}
    if sum(att):
        out["sr"] = sum(succ) / sum(att)
        out["ci95_wilson"] = list(wilson_interval(sum(succ), sum(att)))
        _, lo, hi = bootstrap_ratio_ci(succ, att, n_boot=BOOTSTRAP_N, seed=BOOTSTRAP_SEED)
        out["ci95"] = [lo, hi]
    else:
        out["sr"], out["ci95"] = None, None
    if sum(placed):
        out["scr"] = sum(removed) / sum(placed)
        _, lo, hi = bootstrap_ratio_ci(removed, placed, n_boot=BOOTSTRAP_N, seed=BOOTSTRAP_SEED)
        out["scr_ci95"] = [lo, hi]
    else:
        out["scr"], out["scr_ci95"] = None, None
    out["interval"] = "scenes resampled (Wilson on the pooled attempts beside it)"
    return out


def _paired_test(kind: str, ref: dict, point: dict) -> dict | None:
    """The paired test of a point against the level-0 run of its detector (B = the point, A =
    level 0): trials with the same index and seed, done in both."""
    from sbgrasp.trials.compare import N_PATTERNS, SEED
    from sbgrasp.trials.stats import mcnemar_exact, mcnemar_midp, mcnemar_midp_ci, paired_permutation_test

    common = sorted(i for i in set(ref["units"]) & set(point["units"])
                    if ref["seeds"].get(i) == point["seeds"].get(i))
    if not common:
        return None
    a = [ref["units"][i] for i in common]
    b = [point["units"][i] for i in common]
    if kind == "isolated":
        fa = [u["first_success"] for u in a]
        fb = [u["first_success"] for u in b]
        b_disc = sum(1 for x, y in zip(fa, fb) if x and not y)   # level 0 succeeded, this level failed
        c_disc = sum(1 for x, y in zip(fa, fb) if y and not x)
        lo, hi = mcnemar_midp_ci(b_disc, c_disc, len(common))
        return {"test": "mid-p McNemar on the trial pairs", "n_pairs": len(common),
                "diff": (c_disc - b_disc) / len(common), "ci95": [lo, hi], "p": mcnemar_midp(b_disc, c_disc),
                "p_exact": mcnemar_exact(b_disc, c_disc), "level0_only_success": b_disc,
                "level_only_success": c_disc}
    out: dict = {"test": "paired scene-swap permutation test", "n_pairs": len(common)}
    for key, num, den in (("sr", "successes", "attempts"), ("scr", "objects_removed", "objects_placed")):
        na, da = [u[num] for u in a], [u[den] for u in a]
        nb, db = [u[num] for u in b], [u[den] for u in b]
        if not sum(da) or not sum(db):
            continue
        r = paired_permutation_test(na, da, nb, db, n_resamples=N_PATTERNS, seed=SEED)
        block = {"diff": r.diff, "ci95": list(r.ci), "p": r.p, "method": r.method, "p_mc_se": r.p_mc_se,
                 "n_units": r.n_units}
        if key == "sr":
            out.update(block)
        else:
            out["scr"] = block
    return out if "p" in out else None


def crossing_level(levels, srs, threshold: float = SR_THRESHOLD) -> dict:
    """Where a success rate first falls below ``threshold`` as the level rises: ``{"level": x,
    "status": ...}``. ``reached``: linear interpolation between the last level at or above it and
    the next (below it); ``below at level L``: the lowest level run is already below
    (``level`` = L); ``not reached``: no level run is below it (``level`` None); ``no data``."""
    pts = sorted((float(x), float(s)) for x, s in zip(levels, srs) if s is not None)
    if not pts:
        return {"level": None, "status": "no data"}
    if pts[0][1] < threshold:
        return {"level": pts[0][0], "status": f"below at level {_fmt_level(pts[0][0])}"}
    for (x0, s0), (x1, s1) in zip(pts, pts[1:]):
        if s1 < threshold <= s0:
            return {"level": x0 + (s0 - threshold) / (s0 - s1) * (x1 - x0), "status": "reached",
                    "between": [x0, x1]}
    return {"level": None, "status": "not reached", "highest_level": pts[-1][0]}


def build_sweep(out: str | os.PathLike, *, plan: SweepPlan | None = None, write: bool = True,
                plots: bool = True) -> dict:
    """The sweep of directory ``out`` from whatever runs are finished: ``sweep.json`` (returned),
    ``report.md`` and ``plots/<factor>.png`` (``write``; ``plots``: the pictures). Points list
    every planned detector x factor x level; ``missing`` the runs that are not started, not
    finished (with how many planned trials are done) or not the sweep's."""
    from sbgrasp.trials.results import atomic_write_text, json_safe
    from sbgrasp.trials.stats import holm_adjust

    out = Path(out)
    plan = plan or load_plan(out)
    expected = _expected_trials(plan)
    runs = sweep_runs(plan)
    loaded: dict = {}
    missing: list = []
    for run in runs:
        data, problem = _load_point(out, plan, run, expected)
        loaded[run.path] = data
        if problem is not None:
            missing.append({"path": run.path, "detector": run.spec, "factor": run.factor, "level": run.level,
                            "reason": problem})
            continue
        done = len(data["units"])
        if done < len(expected):
            why = f"{done} of {len(expected)} trials done"
            if data["errored"]:
                why += f", {len(data['errored'])} errored"
            missing.append({"path": run.path, "detector": run.spec, "factor": run.factor, "level": run.level,
                            "reason": why})
    by_key = {(r.factor, r.spec, level_name(r.level)): r for r in runs}
    points: list = []
    thresholds: list = []
    for f in plan.factors:
        for d in plan.detectors:
            spec = d["spec"]
            ref_run = by_key[(None, spec, level_name(0.0))]
            ref = loaded.get(ref_run.path)
            block = []
            for x in plan.levels:
                run = ref_run if level_name(x) == level_name(0.0) else by_key[(f, spec, level_name(x))]
                data = loaded.get(run.path)
                units = [data["units"][i] for i in sorted(data["units"])] if data else []
                point = {"factor": f, "detector": spec, "level": float(x), "run_dir": run.path,
                         "status": "missing" if data is None else
                         ("complete" if len(units) >= len(expected) else "partial"),
                         "trials": len(units), "trials_planned": len(expected),
                         "trials_errored": len(data["errored"]) if data else 0,
                         **_rate_figures(plan.kind, units)}
                if run is not ref_run and data is not None and ref is not None:
                    point["vs_level_0"] = _paired_test(plan.kind, ref, data)
                block.append(point)
            tested = [p for p in block if p.get("vs_level_0")]
            for p, adj in zip(tested, holm_adjust([p["vs_level_0"]["p"] for p in tested]) if tested else []):
                p["vs_level_0"]["p_holm"] = adj
            points.extend(block)
            cross = crossing_level([p["level"] for p in block], [p["sr"] for p in block])
            cross.update(factor=f, detector=spec,
                         levels_missing=[p["level"] for p in block if p["status"] == "missing"])
            thresholds.append(cross)
    result = json_safe({
        "kind": plan.kind,
        "protocol": plan.protocol.get("name"),
        "seed": plan.protocol.get("seed"),
        "protocol_realism_given": plan.realism_given,
        "detectors": plan.detectors,
        "factors": plan.factors,
        "levels": plan.levels,
        "trials_planned": len(expected),
        "threshold": SR_THRESHOLD,
        "sr": ("trial success (the first attempt of each trial), Wilson 95 % interval" if plan.kind == "isolated"
               else "successes / attempts pooled over the scenes, 95 % interval by resampling scenes"),
        "paired_test": ("mid-p McNemar on the trial pairs against level 0 of the same detector"
                        if plan.kind == "isolated" else
                        "paired scene-swap permutation test of SR (and SCR) against level 0 of the same detector"),
        "harsh": plan.harsh,
        "points": points,
        "thresholds": thresholds,
        "missing": missing,
        "complete": not missing,
    })
    if write:
        atomic_write_text(out / SWEEP_FILE, json.dumps(result, indent=2, sort_keys=True) + "\n")
        made = write_plots(out, result) if plots else {}
        atomic_write_text(out / REPORT_FILE, format_report(result, made))
    return result


#: what sweeps must share to be combined into one report (their points are then paired trial by trial)
COMBINE_SAME = ("kind", "protocol", "seed", "levels", "trials_planned", "threshold", "harsh", "factors",
                "protocol_realism_given")


def combine_sweeps(sources, out: str | os.PathLike, *, write: bool = True, plots: bool = True,
                   supersede: bool = False) -> dict:
    """One sweep of several sweeps' ``sweep.json`` (``sources``: their directories), written to
    ``out`` (a directory that is none of them): the detectors of each in turn, their points,
    crossings and missing runs. The sweeps must share the protocol, seed, levels, trial count,
    factors and harsh values (:data:`COMBINE_SAME`), so that trial i is the same scene in every
    point. A detector in two of them is an error, unless ``supersede``: then it is taken from the
    last sweep given that has it (a re-run of that detector), and ``combined_from`` names the
    sweeps it replaced (``superseded``). Each point's ``run_dir`` is given relative to ``out``;
    ``combined_from`` lists the sources (relative to ``out``) and the detectors taken from each.
    Reads only the ``sweep.json`` files: a sweep whose runs are not kept can be combined."""
    from sbgrasp.trials.results import atomic_write_text, json_safe

    out = Path(out)
    srcs = [Path(s) for s in sources]
    if len(srcs) < 2:
        raise SweepError("combining takes at least two sweep directories")
    sweeps = []
    for s in srcs:
        f = s / SWEEP_FILE
        if not f.is_file():
            raise SweepError(f"no {SWEEP_FILE} in {s}: give sweep directories (`sbgrasp sweep ... --report-only` "
                             "writes one from finished runs)")
        try:
            sweeps.append(json.loads(f.read_text()))
        except (OSError, ValueError) as e:
            raise SweepError(f"{f}: not a readable sweep ({e})") from None
        if s.resolve() == out.resolve():
            raise SweepError(f"--out {out} is one of the sweeps combined; write the combination elsewhere")
    first = sweeps[0]
    for s, sw_ in zip(srcs[1:], sweeps[1:]):
        differ = [k for k in COMBINE_SAME if sw_.get(k) != first.get(k)]
        if differ:
            raise SweepError(f"{s} and {srcs[0]} differ in {', '.join(differ)}: only sweeps of the same protocol, "
                             "seed, levels, trials, factors and harsh values can be combined")
    rels = [Path(os.path.relpath(s.resolve(), out.resolve())) for s in srcs]
    owner: dict = {}      # detector spec -> index of the sweep it is taken from
    replaced: dict = {}   # index of a sweep -> {detector: [the sweeps (relative dirs) it replaced there]}
    for i, (s, sw_) in enumerate(zip(srcs, sweeps)):
        for d in sw_["detectors"]:
            j = owner.get(d["spec"])
            if j is not None and not supersede:
                raise SweepError(f"detector {d['spec']!r} is in both {srcs[j]} and {s} (--supersede takes it "
                                 "from the last sweep given)")
            if j is not None:
                earlier = replaced.get(j, {}).pop(d["spec"], [])
                replaced.setdefault(i, {})[d["spec"]] = [*earlier, str(rels[j])]
            owner[d["spec"]] = i
    detectors, points, thresholds, missing, combined_from = [], [], [], [], []
    for i, (rel, sw_) in enumerate(zip(rels, sweeps)):
        mine = {d["spec"] for d in sw_["detectors"] if owner[d["spec"]] == i}
        if not mine:
            raise SweepError(f"every detector of {srcs[i]} is taken from a later sweep: leave it out")
        detectors += [{**d, "dir": str(rel / d["dir"])} for d in sw_["detectors"] if d["spec"] in mine]
        points += [{**p, "run_dir": str(rel / p["run_dir"])} for p in sw_["points"] if p["detector"] in mine]
        thresholds += [c for c in sw_["thresholds"] if c["detector"] in mine]
        missing += [{**m, "path": str(rel / m["path"])} for m in sw_["missing"] if m["detector"] in mine]
        entry = {"dir": str(rel), "detectors": [d["spec"] for d in sw_["detectors"] if d["spec"] in mine]}
        if replaced.get(i):
            entry["superseded"] = replaced[i]
        combined_from.append(entry)
    # the order of build_sweep: factor by factor, detector by detector, level by level
    f_ix = {f: i for i, f in enumerate(first["factors"])}
    d_ix = {d["spec"]: i for i, d in enumerate(detectors)}
    points.sort(key=lambda p: (f_ix[p["factor"]], d_ix[p["detector"]], p["level"]))
    thresholds.sort(key=lambda c: (f_ix[c["factor"]], d_ix[c["detector"]]))
    result = json_safe({**first, "detectors": detectors, "points": points, "thresholds": thresholds,
                        "missing": missing, "complete": not missing, "combined_from": combined_from})
    if write:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / SWEEP_FILE, json.dumps(result, indent=2, sort_keys=True) + "\n")
        made = write_plots(out, result) if plots else {}
        atomic_write_text(out / REPORT_FILE, format_report(result, made))
    return result


# --------------------------------------------------------------------------- report and plots


def describe_harsh(factor: str, values: dict) -> str:
    """What level 1 of a factor is, in words (its harsh values)."""
    v = values or {}

    def rng(key):
        r = v.get(key)
        return "built" if r is None else f"{r[0]:g}-{r[1]:g}"

    if factor == "camera":
        return (f"calibration error {v.get('translation_std_mm', 0):g} mm and {v.get('rotation_std_deg', 0):g} deg "
                "per axis (std)")
    if factor == "execution":
        return (f"TCP error {v.get('translation_std_mm', 0):g} mm and {v.get('rotation_std_deg', 0):g} deg "
                "per axis (std)")
    if factor == "stereo":
        sub = v.get("subpixel_px")
        return (f"matching window {v.get('window_px', 0):g} px, flying pixels {v.get('flying_pixel_px', 0):g} px"
                + ("" if sub is None else f", subpixel {sub:g} px"))
    if factor == "objects":
        return (f"friction metal {rng('friction_metal')}, plastic {rng('friction_glossy_plastic')}, default "
                f"{rng('friction_default')}; mass {100 * v.get('mass_rel_std', 0):g} %, centre of mass "
                f"{100 * v.get('com_offset_rel_std', 0):g} % of the extent (std)")
    if factor == "gripper":
        return (f"pad friction {rng('pad_friction')}, stiffness {v.get('pad_stiffness_n_per_m', 0):g} N/m, "
                f"damping {v.get('pad_damping_n_s_per_m', 0):g} N s/m")
    return ", ".join(f"{k} {val}" for k, val in v.items())


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _cell(p: dict) -> str:
    if p.get("sr") is None:
        return "-" if p["status"] == "missing" else "no trials"
    ci = p.get("ci95")
    s = _pct(p["sr"]) + (f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]" if ci else "")
    if p["status"] == "partial":
        s += f" ({p['trials']}/{p['trials_planned']})"
    return s


def _test_cell(p: dict) -> str:
    t = p.get("vs_level_0")
    if not t:
        return "-"
    ci = t.get("ci95") or [None, None]
    s = f"{100 * t['diff']:+.1f} pp"
    if ci[0] is not None:
        s += f" [{100 * ci[0]:+.1f}, {100 * ci[1]:+.1f}]"
    p_ = t.get("p")
    s += f", p {p_:.4f}" if p_ is not None and p_ > 1e-4 else ", p <=0.0001"
    return s


def _crossing_text(c: dict) -> str:
    if c["status"] == "reached":
        a, b = c["between"]
        text = f"{c['level']:.2f} (between {_fmt_level(a)} and {_fmt_level(b)})"
    else:
        text = c["status"]
    if c.get("levels_missing"):
        text += f"; level {', '.join(_fmt_level(x) for x in c['levels_missing'])} missing"
    return text


def format_report(sweep: dict, plots: dict | None = None) -> str:
    """``report.md`` of a sweep dict (:func:`build_sweep`)."""
    plots = plots or {}
    kind = sweep["kind"]
    lines = [f"# Robustness sweep: {sweep['protocol']}", ""]
    lines.append(f"Protocol `{sweep['protocol']}` ({kind}), seed {sweep['seed']}, {sweep['trials_planned']} trials "
                 "per run "
                 "(the same trials in every run: paired across levels and detectors). Detectors: "
                 + ", ".join(f"`{d['spec']}`" for d in sweep["detectors"]) + ". Levels: "
                 + ", ".join(_fmt_level(x) for x in sweep["levels"])
                 + " (0: the factor off, the ideal cell; 1: its harsh values; every other factor off).")
    lines += ["", f"SR: {sweep['sr']}. Against level 0: {sweep['paired_test']}, B - A = the level less level 0 "
              "(p-values Holm-adjusted over the levels of one factor and detector in `sweep.json`)."]
    if sweep.get("combined_from"):
        def part(c: dict) -> str:
            text = f"`{c['dir']}` (" + ", ".join(f"`{d}`" for d in c["detectors"]) + ")"
            gone = c.get("superseded") or {}
            if gone:
                text += " (re-runs, replacing " + ", ".join(
                    f"`{d}` of " + ", ".join(f"`{x}`" for x in dirs) for d, dirs in gone.items()) + ")"
            return text

        parts = [part(c) for c in sweep["combined_from"]]
        lines += ["", "Combined from the sweeps " + ", ".join(parts) + " (`sbgrasp sweep --combine`): the same "
                  "protocol, seed, trials and harsh values, so every point is paired with every other; each "
                  "sweep's own report says how it was run."]
    if sweep.get("protocol_realism_given") not in (None, "ideal"):
        lines += ["", f"The protocol's own realism ({json.dumps(sweep['protocol_realism_given'])}) is replaced by the "
                  "sweep's."]
    if sweep["missing"]:
        lines += ["", f"**Incomplete**: {len(sweep['missing'])} run(s) missing or unfinished (`sbgrasp sweep ... "
                  "--resume` finishes them):", ""]
        for m in sweep["missing"][:40]:
            lines.append(f"- `{m['path']}`: {m['reason']}")
        if len(sweep["missing"]) > 40:
            lines.append(f"- and {len(sweep['missing']) - 40} more (`sweep.json` lists them all)")
    lines += ["", f"## Level where SR falls below {100 * sweep['threshold']:.0f} %", "",
              "Linear interpolation between the two levels around the first crossing.", "",
              "| factor | " + " | ".join(f"`{d['spec']}`" for d in sweep["detectors"]) + " |",
              "|---|" + "---|" * len(sweep["detectors"])]
    cross = {(c["factor"], c["detector"]): c for c in sweep["thresholds"]}
    for f in sweep["factors"]:
        lines.append(f"| {f} | " + " | ".join(_crossing_text(cross[(f, d["spec"])]) for d in sweep["detectors"]) + " |")
    by = {}
    for p in sweep["points"]:
        by.setdefault(p["factor"], {}).setdefault(p["detector"], {})[level_name(p["level"])] = p
    for f in sweep["factors"]:
        lines += ["", f"## {f}", "", f"Level 1: {describe_harsh(f, sweep['harsh'].get(f))}.", ""]
        if f in plots:
            lines += [f"![SR against the level of {f}, one line per detector]({plots[f]})", ""]
        lines += ["| detector | " + " | ".join(_fmt_level(x) for x in sweep["levels"]) + " |",
                  "|---|" + "---|" * len(sweep["levels"])]
        for d in sweep["detectors"]:
            row = by.get(f, {}).get(d["spec"], {})
            lines.append(f"| `{d['spec']}` | " + " | ".join(_cell(row[level_name(x)]) for x in sweep["levels"]) + " |")
        lines += ["", "Against level 0 (B - A, 95 % interval, two-sided p):", "",
                  "| detector | " + " | ".join(_fmt_level(x) for x in sweep["levels"][1:]) + " |",
                  "|---|" + "---|" * (len(sweep["levels"]) - 1)]
        for d in sweep["detectors"]:
            row = by.get(f, {}).get(d["spec"], {})
            lines.append(f"| `{d['spec']}` | " + " | ".join(_test_cell(row[level_name(x)])
                                                            for x in sweep["levels"][1:]) + " |")
        if kind == "clutter":
            lines += ["", "SCR:", "", "| detector | " + " | ".join(_fmt_level(x) for x in sweep["levels"]) + " |",
                      "|---|" + "---|" * len(sweep["levels"])]
            for d in sweep["detectors"]:
                row = by.get(f, {}).get(d["spec"], {})
                lines.append(f"| `{d['spec']}` | " + " | ".join(
                    _cell({**row[level_name(x)], "sr": row[level_name(x)].get("scr"),
                           "ci95": row[level_name(x)].get("scr_ci95")}) for x in sweep["levels"]) + " |")
    where = ("in each combined sweep's directory (the points' `run_dir` in `sweep.json`, relative to this one): "
             if sweep.get("combined_from") else "")
    lines += ["", f"Runs: {where}`ideal/<detector>/` (level 0, shared by the factors) and "
              "`<factor>/<detector>/level_<x>/`; each is an ordinary run directory (`sbgrasp report`, `sbgrasp "
              "compare`).", ""]
    return "\n".join(lines)


def write_plots(out: str | os.PathLike, sweep: dict) -> dict:
    """``plots/<factor>.png``: SR against the level, one line per detector, 95 % intervals as error
    bars, the 80 % line dashed. Returns ``{factor: relative path}`` of the plots written."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from sbgrasp.trials.figures import save_figure_png

    out = Path(out)
    made = {}
    n_det = max(1, len(sweep["detectors"]))
    span = max(sweep["levels"]) - min(sweep["levels"]) or 1.0
    for f in sweep["factors"]:
        fig = Figure(figsize=(6.4, 4.0), dpi=100)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(111)
        drawn = False
        for j, d in enumerate(sweep["detectors"]):
            pts = sorted((p for p in sweep["points"] if p["factor"] == f and p["detector"] == d["spec"]
                          and p.get("sr") is not None), key=lambda p: p["level"])
            if not pts:
                continue
            shift = (j - (n_det - 1) / 2) * 0.01 * span   # error bars of the detectors side by side
            x = np.array([p["level"] for p in pts]) + shift
            y = np.array([100 * p["sr"] for p in pts])
            lo = np.array([100 * (p["ci95"][0] if p.get("ci95") else p["sr"]) for p in pts])
            hi = np.array([100 * (p["ci95"][1] if p.get("ci95") else p["sr"]) for p in pts])
            ax.errorbar(x, y, yerr=[np.maximum(y - lo, 0), np.maximum(hi - y, 0)], marker="o", ms=4, capsize=3,
                        lw=1.5, label=d["spec"])
            drawn = True
        ax.axhline(100 * sweep["threshold"], color="0.5", ls="--", lw=1)
        ax.annotate(f"{100 * sweep['threshold']:.0f} %", (1.0, 100 * sweep["threshold"]),
                    xycoords=("axes fraction", "data"), xytext=(-2, 2), textcoords="offset points", ha="right",
                    va="bottom", fontsize=7, color="0.4")
        ax.set_xlabel(f"level of {f} (0: off, 1: harsh)")
        ax.set_ylabel("SR (%)")
        ax.set_ylim(-2, 102)
        ax.set_xticks(sweep["levels"])
        ax.set_xticklabels([_fmt_level(x) for x in sweep["levels"]])
        ax.set_title(f"{sweep['protocol']}: SR vs {f} ({sweep['trials_planned']} paired trials per point)", fontsize=10)
        if drawn:
            ax.legend(fontsize=8, loc="lower left")
        fig.text(0.01, 0.01, f"1 = {describe_harsh(f, sweep['harsh'].get(f))}"[:150], fontsize=6.5, color="0.35")
        fig.subplots_adjust(left=0.1, right=0.98, top=0.92, bottom=0.17)
        path = out / PLOTS_DIR / f"{f}.png"
        save_figure_png(fig, path)
        fig.clear()
        made[f] = f"{PLOTS_DIR}/{f}.png"
    return made

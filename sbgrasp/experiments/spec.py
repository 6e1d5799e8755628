"""Experiment specs: the runs, planned comparisons and AP models behind one results table.

A spec is a JSON file (``experiments/<name>.json``)::

    {"name": "table3_test", "title": "...", "about": "...",
     "results_dir": "docs/results/table3_test",
     "weights": {"baseline": "<sha256, first 16 hex>", ...},
     "runs": [{"id": "clutter_test_baseline", "protocol": "clutter_test", "detector": "baseline",
               "physics": {"min_object_mass_kg": 0.0}, "label": "baseline"}, ...],
     "planned": [["clutter_test_baseline", "clutter_test_full"], ...],
     "ap": {"dataset": "ap_test", "data_dir": "runs/ap_test",
            "models": {"baseline": "baseline", ...}, "planned": [["baseline", "full"], ...]},
     "headline": {"detectors": ["antipodal", "baseline", "full", "full+obs"], ...},
     "gaps": [["isolated_test_baseline", "isolated_shapes_test_baseline"], ...]}

``gaps``: pairs [A, B] of isolated runs on different trials (one object set, then another), rendered
as the gap SR(A) - SR(B) with Newcombe's interval for independent rates (the generalization gap:
the detector's own shapes against novel shapes).

A run's folder is ``results_dir/<id>``, or ``folder`` (relative to the repository root) for a run
another table holds, so that two tables share one run instead of a copy; an AP model's report
``results_dir/ap/<label>.json``.
Paths are relative to the repository root (the spec file's parent's parent).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

_ID = re.compile(r"^[A-Za-z0-9_.+-]+$")
OVERRIDE_SECTIONS = ("camera", "physics", "gripper", "attempt")


class SpecError(ValueError):
    """An experiment spec is missing, malformed or inconsistent (the message names the field)."""


@dataclass(frozen=True)
class RunSpec:
    """One run: ``id`` (its folder under the results dir), a shipped ``protocol`` by name with
    settings ``overrides`` (section -> {setting: value}), a ``detector`` spec, a ``label`` for the
    tables (default: the detector) and ``detector_kwargs``."""

    id: str
    protocol: str
    detector: str
    label: str = ""
    overrides: dict = field(default_factory=dict)
    detector_kwargs: dict = field(default_factory=dict)
    folder: str = ""  # a run another table holds (relative to the repository root); "" = results_dir/id

    @property
    def variant(self) -> str:
        """What sets the run apart from the shipped protocol: "" or e.g. "physics.min_object_mass_kg=0.0"."""
        return ", ".join(f"{s}.{k}={v}" for s in sorted(self.overrides) for k, v in sorted(self.overrides[s].items()))

    def protocol_object(self):
        from sbgrasp.trials.protocol import builtin_protocol

        base = builtin_protocol(self.protocol)
        return base.with_overrides(**{s: {**getattr(base, s), **v} for s, v in self.overrides.items()})


@dataclass(frozen=True)
class APSpec:
    """AP models on a dataset preset: ``models`` label -> detector spec, ``planned`` label pairs."""

    dataset: str
    data_dir: str
    models: dict
    planned: tuple = ()


@dataclass(frozen=True)
class ExperimentSpec:
    name: str
    title: str
    about: str
    results_dir: Path
    runs: tuple
    planned: tuple
    weights: dict
    ap: APSpec | None
    headline: dict
    path: Path
    root: Path
    planned_before_runs: bool = True
    test_runs: tuple = ()
    gaps: tuple = ()

    def run(self, run_id: str) -> RunSpec:
        for r in self.runs:
            if r.id == run_id:
                return r
        raise SpecError(f"{self.path}: no run {run_id!r}")

    def run_dir(self, run: RunSpec) -> Path:
        return self.root / run.folder if run.folder else self.results_dir / run.id

    def ap_report(self, label: str) -> Path:
        return self.results_dir / "ap" / f"{label}.json"

    @property
    def table_path(self) -> Path:
        return self.results_dir / "table.md"


def _need(d: dict, key: str, kind, where: str):
    if key not in d:
        raise SpecError(f"{where}: field {key!r} is missing")
    v = d[key]
    if not isinstance(v, kind) or (isinstance(v, str) and not v):
        raise SpecError(f"{where}: field {key!r} must be {getattr(kind, '__name__', kind)}, got {v!r}")
    return v


def load_spec(path: str | Path) -> ExperimentSpec:
    """Read and check a spec; :class:`SpecError` names the file and the field."""
    path = Path(path).resolve()
    if not path.is_file():
        raise SpecError(f"experiment spec not found: {path}")
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SpecError(f"experiment spec {path} is not valid JSON: {exc}") from exc
    where = str(path)
    if not isinstance(d, dict):
        raise SpecError(f"{where}: a spec is a JSON object")
    known = {"name", "title", "about", "results_dir", "runs", "planned", "planned_before_runs", "weights", "ap",
             "headline", "test_runs", "gaps"}
    unknown = sorted(set(d) - known)
    if unknown:
        raise SpecError(f"{where}: unknown field(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    root = path.parent.parent
    runs = []
    for i, r in enumerate(_need(d, "runs", list, where)):
        w = f"{where}: runs[{i}]"
        if not isinstance(r, dict):
            raise SpecError(f"{w} must be an object")
        bad = sorted(set(r) - {"id", "protocol", "detector", "label", "detector_kwargs", "folder", *OVERRIDE_SECTIONS})
        if bad:
            raise SpecError(f"{w}: unknown field(s) {', '.join(bad)}")
        rid = _need(r, "id", str, w)
        if not _ID.match(rid):
            raise SpecError(f"{w}: id {rid!r} may hold only letters, digits and _ . + -")
        overrides = {s: dict(r[s]) for s in OVERRIDE_SECTIONS if s in r}
        folder = r.get("folder", "")
        if not isinstance(folder, str) or folder.startswith("/") or ".." in Path(folder).parts:
            raise SpecError(f"{w}: folder must be a path inside the repository (relative), got {folder!r}")
        runs.append(RunSpec(rid, _need(r, "protocol", str, w), _need(r, "detector", str, w),
                            str(r.get("label") or r["detector"]), overrides, dict(r.get("detector_kwargs") or {}),
                            folder))
    ids = [r.id for r in runs]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise SpecError(f"{where}: run id(s) {', '.join(dup)} given more than once")
    planned = []
    for i, pair in enumerate(d.get("planned", [])):
        if not (isinstance(pair, list) and len(pair) == 2 and all(p in ids for p in pair)):
            raise SpecError(f"{where}: planned[{i}] must be [A, B], two run ids of this spec, got {pair!r}")
        planned.append(tuple(pair))
    gaps = []
    for i, pair in enumerate(d.get("gaps", [])):
        if not (isinstance(pair, list) and len(pair) == 2 and all(p in ids for p in pair)):
            raise SpecError(f"{where}: gaps[{i}] must be [A, B], two run ids of this spec, got {pair!r}")
        gaps.append(tuple(pair))
    ap = None
    if d.get("ap") is not None:
        a = d["ap"]
        w = f"{where}: ap"
        models = _need(a, "models", dict, w)
        ap_planned = []
        for i, pair in enumerate(a.get("planned", [])):
            if not (isinstance(pair, list) and len(pair) == 2 and all(p in models for p in pair)):
                raise SpecError(f"{w}: planned[{i}] must be [A, B], two model labels, got {pair!r}")
            ap_planned.append(tuple(pair))
        ap = APSpec(_need(a, "dataset", str, w), _need(a, "data_dir", str, w), dict(models), tuple(ap_planned))
    weights = d.get("weights", {})
    if not isinstance(weights, dict) or not all(isinstance(v, str) for v in weights.values()):
        raise SpecError(f"{where}: field 'weights' must map detector names to sha256 prefixes")
    return ExperimentSpec(
        name=_need(d, "name", str, where), title=_need(d, "title", str, where), about=str(d.get("about", "")),
        results_dir=root / _need(d, "results_dir", str, where), runs=tuple(runs), planned=tuple(planned),
        weights=dict(weights), ap=ap, headline=dict(d.get("headline") or {}), path=path, root=root,
        planned_before_runs=bool(d.get("planned_before_runs", True)), test_runs=_test_runs(d.get("test_runs", []), where),
        gaps=tuple(gaps))


def _test_runs(items, where: str) -> tuple:
    """The log of test-protocol runs: ``[{"commit": sha prefix, "changed": what changed since the
    last test run}]``, oldest first; every commit a run of the table records must be listed."""
    out = []
    if not isinstance(items, list):
        raise SpecError(f"{where}: field 'test_runs' must be a list of {{commit, changed}} objects")
    for i, t in enumerate(items):
        if not (isinstance(t, dict) and isinstance(t.get("commit"), str) and len(t["commit"]) >= 7
                and isinstance(t.get("changed"), str) and t["changed"]):
            raise SpecError(f"{where}: test_runs[{i}] must be {{\"commit\": sha (>= 7 hex), \"changed\": text}}")
        out.append({"commit": t["commit"], "changed": t["changed"]})
    return tuple(out)


def specs_dir(root: Path | None = None) -> Path:
    """The repository's ``experiments/`` folder."""
    from sbgrasp.paths import repository_root

    return (root or repository_root()) / "experiments"

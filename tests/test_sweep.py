"""The robustness sweep (sbgrasp.trials.sweep, ``sbgrasp sweep``) without the simulator: names and
levels, the plan and its runs, the figures of sweep.json from synthetic runs (checked against the
project's statistics and ``sbgrasp compare``), missing and foreign runs, a sweep stopped in the
middle, resume, and bad input on the command line. The one real sweep is in test_sweep_sim.py."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from synthetic_runs import write_synthetic_run

from sbgrasp.trials import sweep as sw
from sbgrasp.trials.protocol import resolve_protocol

N = 8  # trials per synthetic run


def _plan(kind="isolated", detectors=("antipodal", "full+obs"), factors=("camera", "objects"),
          levels=(0, 0.5, 1), limit=N, **over):
    proto = resolve_protocol(kind, None)
    if kind == "clutter":
        proto = proto.with_overrides(scenes=over.pop("scenes", N))
        limit = None
    return sw.make_plan(kind, proto, list(detectors), list(factors), list(levels), limit, load_detectors=False)


def _fake(out: Path, plan, run, p, *, n=N, detector=None):
    """A synthetic run in the sweep's layout whose config is the one the sweep expects (trial seeds
    are shared by every run written with the same seed: paired)."""
    d = out / run.path
    write_synthetic_run(d, kind=plan.kind, n_trials=n, seed=7, p_success=p, detector=detector or run.spec)
    cfg = json.loads((d / "config.json").read_text())
    cfg["protocol"] = sw.run_protocol(plan, run).to_dict()
    (d / "config.json").write_text(json.dumps(cfg))
    return d


def _rate(run):
    """SR of a synthetic point: camera degrades fast, objects slowly; full+obs a little better."""
    drop = 0.6 if run.factor == "camera" else 0.1
    return min(1.0, 0.95 + (0.04 if run.spec == "full+obs" else 0.0) - drop * run.level)


def _sweep(tmp_path, plan, skip=()):
    out = tmp_path / "sweep"
    out.mkdir()
    sw.write_plan(out, plan)
    for run in sw.sweep_runs(plan):
        if run.path not in skip:
            _fake(out, plan, run, _rate(run))
    return out


# --------------------------------------------------------------------------- names and checks


def test_detector_names_are_clean_and_unique():
    assert sw.detector_dirname("antipodal") == "antipodal"
    assert sw.detector_dirname("full+obs") == "full_obs"
    assert sw.detector_dirname("physics-oracle") == "physics-oracle"
    name = sw.detector_dirname("full@runs/train/full/final.pt")
    assert name == "full_runs_train_full_final.pt" and "/" not in name and "@" not in name
    assert sw.detector_dirname("remote:127.0.0.1:5757") == "remote_127.0.0.1_5757"
    assert sw.detector_dirname("../x") == "x"
    taken = {"full_obs"}
    other = sw.detector_dirname("full_obs", taken)
    assert other.startswith("full_obs-") and len(other) == len("full_obs-") + 8
    long = sw.detector_dirname("mypkg.detectors:" + "x" * 200)
    assert len(long) <= 48
    plan = _plan(detectors=("full+obs", "full_obs"))
    assert [d["dir"] for d in plan.detectors][0] == "full_obs"
    assert len({d["dir"] for d in plan.detectors}) == 2


def test_level_names():
    assert [sw.level_name(x) for x in (0, 0.25, 0.5, 1.0, 2, 1 / 3)] == [
        "level_0", "level_0.25", "level_0.5", "level_1", "level_2", "level_0.333333"]


def test_levels_are_checked():
    assert sw.check_levels(None, ["camera"]) == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert sw.check_levels([1, 0, 0.5], ["camera"]) == [0.0, 0.5, 1.0]
    assert sw.check_levels([0, 1.5, 2], ["camera", "stereo", "execution"])[-1] == 2.0
    cases = [([0.5, 1], ["camera"], "must include 0"), ([0], ["camera"], "at least two levels"),
             ([0, -0.5], ["camera"], "below 0"), ([0, 0.1, 0.1000000001], ["camera"], "same to 6 decimals"),
             ([0, float("nan")], ["camera"], "finite number"), ([0, 2.5], ["camera"], "from 0 to 2"),
             ([0, 1.5], ["camera", "objects"], "friction would leave the cited ranges"),
             ([0, 1.1], ["gripper"], "softer than PyBullet")]
    for levels, factors, fragment in cases:
        with pytest.raises(sw.SweepError, match=fragment):
            sw.check_levels(levels, factors)


def test_factors_and_detectors_are_checked():
    from sbgrasp.sim.realism import FAMILIES

    assert sw.check_factors(["all"]) == list(FAMILIES)
    with pytest.raises(sw.SweepError, match="the factors are camera, stereo, execution, objects, gripper"):
        sw.check_factors(["lighting"])
    with pytest.raises(sw.SweepError, match="given twice"):
        sw.check_factors(["camera", "camera"])
    with pytest.raises(sw.SweepError, match="no factor"):
        sw.check_factors([])
    with pytest.raises(sw.SweepError, match="no detector"):
        sw.check_detectors([])
    with pytest.raises(sw.SweepError, match="given twice"):
        sw.check_detectors(["antipodal", "antipodal"], load=False)
    assert sw.check_detectors(["antipodal", "full+obs"]) == ["antipodal", "full+obs"]  # shipped: nothing loaded


def test_point_realism_is_one_harsh_factor_scaled_by_the_level():
    from sbgrasp.sim.realism import FAMILIES, HARSH, resolve_realism

    assert sw.point_realism("camera", 0.0) == "ideal" and sw.point_realism(None, 1.0) == "ideal"
    for f in FAMILIES:
        cfg = resolve_realism(sw.point_realism(f, 0.5))
        want = HARSH.only(f).with_level(0.5)
        assert cfg.level == 0.5
        assert [n for n in FAMILIES if cfg.family_active(n)] == [f]
        assert {n: cfg.to_dict()[n] for n in FAMILIES} == {n: want.to_dict()[n] for n in FAMILIES}


def test_the_runs_of_a_plan_and_their_protocols():
    plan = _plan()
    runs = sw.sweep_runs(plan)
    assert [r.path for r in runs] == [
        "ideal/antipodal", "ideal/full_obs",
        "camera/antipodal/level_0.5", "camera/full_obs/level_0.5",
        "camera/antipodal/level_1", "camera/full_obs/level_1",
        "objects/antipodal/level_0.5", "objects/full_obs/level_0.5",
        "objects/antipodal/level_1", "objects/full_obs/level_1"]
    protos = [sw.run_protocol(plan, r) for r in runs]
    assert len({p.seed for p in protos}) == 1 and len({p.name for p in protos}) == 1
    assert protos[0].realism == "ideal" and protos[-1].realism["objects"]["mass_rel_std"] == 0.15
    # the plan survives its JSON file
    again = sw.SweepPlan.from_dict(json.loads(json.dumps(plan.to_dict())))
    assert again == plan and sw.sweep_runs(again) == runs


# --------------------------------------------------------------------------- figures


def test_crossing_level():
    assert sw.crossing_level([0, 0.5, 1], [0.9, 0.7, 0.5]) == {"level": pytest.approx(0.25), "status": "reached",
                                                               "between": [0.0, 0.5]}
    assert sw.crossing_level([0, 0.5, 1], [0.9, 0.85, 0.8])["status"] == "not reached"
    assert sw.crossing_level([0, 1], [0.7, 0.9]) == {"level": 0.0, "status": "below at level 0"}
    assert sw.crossing_level([0, 1], [None, None]) == {"level": None, "status": "no data"}
    # the first crossing, whatever comes after it; missing points are skipped
    c = sw.crossing_level([0, 0.25, 0.5, 0.75, 1], [0.9, None, 0.7, 0.9, 0.6])
    assert c["status"] == "reached" and c["between"] == [0.0, 0.5] and c["level"] == pytest.approx(0.25)


def test_isolated_sweep_json_from_synthetic_runs(tmp_path):
    from sbgrasp.trials.results import load_run
    from sbgrasp.trials.stats import holm_adjust, mcnemar_midp, mcnemar_midp_ci, wilson_interval
    from sbgrasp.trials.summary import trial_units

    plan = _plan()
    out = _sweep(tmp_path, plan)
    result = sw.build_sweep(out, plots=False)   # the plots: test_report_only_rebuilds_the_report
    assert result["complete"] and not result["missing"]
    assert json.loads((out / "sweep.json").read_text()) == result
    pts = {(p["factor"], p["detector"], p["level"]): p for p in result["points"]}
    assert len(pts) == 2 * 2 * 3
    # level 0 is the shared ideal run, the same point under every factor
    assert pts[("camera", "antipodal", 0.0)]["run_dir"] == pts[("objects", "antipodal", 0.0)]["run_dir"] == \
        "ideal/antipodal"
    for (f, det, level), p in pts.items():
        units = trial_units(load_run(out / p["run_dir"], warn=False))
        k = sum(u["first_success"] for u in units)
        assert p["status"] == "complete" and p["trials"] == N
        assert p["sr"] == k / N and p["ci95"] == list(wilson_interval(k, N))
        if level == 0:
            assert "vs_level_0" not in p
            continue
        ref = {u["trial"]: u["first_success"] for u in trial_units(load_run(out / "ideal" / plan.dir_of(det),
                                                                             warn=False))}
        b = sum(1 for u in units if ref[u["trial"]] and not u["first_success"])
        c = sum(1 for u in units if u["first_success"] and not ref[u["trial"]])
        t = p["vs_level_0"]
        assert (t["level0_only_success"], t["level_only_success"], t["n_pairs"]) == (b, c, N)
        assert t["p"] == mcnemar_midp(b, c) and t["ci95"] == list(mcnemar_midp_ci(b, c, N))
        assert t["diff"] == pytest.approx((c - b) / N)
    for f in plan.factors:
        for det in plan.specs:
            tests = [pts[(f, det, x)]["vs_level_0"] for x in (0.5, 1.0)]
            assert [t["p_holm"] for t in tests] == holm_adjust([t["p"] for t in tests])
    cross = {(c["factor"], c["detector"]): c for c in result["thresholds"]}
    camera = [pts[("camera", "antipodal", x)]["sr"] for x in (0.0, 0.5, 1.0)]
    assert cross[("camera", "antipodal")] == {**sw.crossing_level([0, 0.5, 1], camera), "factor": "camera",
                                              "detector": "antipodal", "levels_missing": []}
    assert cross[("camera", "antipodal")]["status"] == "reached"
    # the report: a section per factor
    report = (out / "report.md").read_text()
    for f in plan.factors:
        assert f"## {f}" in report and "plots/" not in report
    assert "| `full+obs` |" in report and "Level where SR falls below 80 %" in report
    assert "calibration error 3 mm and 0.6 deg per axis" in report
    # rebuilt from the same runs: the same figures
    assert sw.build_sweep(out, write=False) == result


def test_missing_partial_and_foreign_runs_are_listed_not_used(tmp_path):
    plan = _plan()
    out = _sweep(tmp_path, plan, skip={"camera/antipodal/level_1", "objects/full_obs/level_0.5",
                                       "objects/antipodal/level_1"})
    run = {r.path: r for r in sw.sweep_runs(plan)}
    _fake(out, plan, run["objects/full_obs/level_0.5"], 0.9, n=5)        # killed after 5 trials
    _fake(out, plan, run["objects/antipodal/level_1"], 0.9, detector="oracle")  # not this detector's
    result = sw.build_sweep(out, plots=False)
    assert not result["complete"]
    why = {m["path"]: m["reason"] for m in result["missing"]}
    assert why == {"camera/antipodal/level_1": "not started",
                   "objects/full_obs/level_0.5": f"5 of {N} trials done",
                   "objects/antipodal/level_1": "holds a run of detector 'oracle', not 'antipodal'"}
    pts = {(p["factor"], p["detector"], p["level"]): p for p in result["points"]}
    assert pts[("camera", "antipodal", 1.0)]["status"] == "missing" and pts[("camera", "antipodal", 1.0)]["sr"] is None
    partial = pts[("objects", "full+obs", 0.5)]
    assert partial["status"] == "partial" and partial["trials"] == 5 and partial["vs_level_0"]["n_pairs"] == 5
    cross = {(c["factor"], c["detector"]): c for c in result["thresholds"]}
    assert cross[("camera", "antipodal")]["levels_missing"] == [1.0]
    report = (out / "report.md").read_text()
    assert "**Incomplete**: 3 run(s)" in report and "`camera/antipodal/level_1`: not started" in report
    # a run of another realism (or protocol) is not the sweep's either
    cfg_path = out / "camera" / "full_obs" / "level_1" / "config.json"
    cfg = json.loads(cfg_path.read_text())
    cfg["protocol"]["realism"] = sw.point_realism("camera", 0.5)
    cfg_path.write_text(json.dumps(cfg))
    why = {m["path"]: m["reason"] for m in sw.build_sweep(out, write=False)["missing"]}
    assert why["camera/full_obs/level_1"] == "holds a run of another protocol or realism than the sweep's"


def test_clutter_sweep_tests_are_those_of_compare(tmp_path):
    from sbgrasp.trials.compare import compare_runs

    plan = _plan("clutter", detectors=("antipodal",), factors=("execution",), levels=(0, 1), scenes=N)
    out = _sweep(tmp_path, plan)
    result = sw.build_sweep(out, plots=False)
    p = next(p for p in result["points"] if p["level"] == 1.0)
    cmp = compare_runs(out / "ideal" / "antipodal", out / p["run_dir"], quiet=True)["tests"]
    t = p["vs_level_0"]
    assert t["test"] == "paired scene-swap permutation test" and t["n_pairs"] == N
    assert (t["diff"], t["p"], t["ci95"]) == (cmp["sr"]["diff"], cmp["sr"]["p"], cmp["sr"]["ci95"])
    assert (t["scr"]["diff"], t["scr"]["p"]) == (cmp["scr"]["diff"], cmp["scr"]["p"])
    assert p["sr"] == p["successes"] / p["attempts"] and p["scr"] == p["objects_removed"] / p["objects_placed"]
    assert p["ci95"] != p["ci95_wilson"]   # scenes resampled, Wilson beside it
    assert "SCR:" in (out / "report.md").read_text()


# --------------------------------------------------------------------------- running, stopping, resuming


class _FakeRunner:
    """Stands in for run_trials: writes a synthetic run for each call; ``fail`` maps a run path to
    the exception its call raises."""

    def __init__(self, plan, out, fail=None):
        self.plan, self.out, self.fail, self.calls = plan, out, dict(fail or {}), []
        self.by_dir = {str(out / r.path): r for r in sw.sweep_runs(plan)}

    def __call__(self, protocol, detector, opts):
        run = self.by_dir[opts.out_dir]
        assert protocol.to_dict() == sw.run_protocol(self.plan, run).to_dict() and detector == run.spec
        assert opts.resume and opts.limit == self.plan.limit
        self.calls.append(run.path)
        if run.path in self.fail:
            raise self.fail.pop(run.path)
        _fake(self.out, self.plan, run, _rate(run))
        return {"trials": N, "first_attempt_sr": 0.5, "first_attempt_successes": N // 2}


def test_a_sweep_stopped_in_the_middle_keeps_its_runs_and_resume_finishes_it(tmp_path, monkeypatch):
    import sbgrasp.trials.runner as runner

    plan = _plan(detectors=("antipodal",), factors=("camera",), levels=(0, 0.5, 1))
    out = tmp_path / "sweep"
    fake = _FakeRunner(plan, out, fail={"camera/antipodal/level_0.5": RuntimeError("worker 0 could not start"),
                                        "camera/antipodal/level_1": KeyboardInterrupt()})
    monkeypatch.setattr(runner, "run_trials", fake)
    with pytest.raises(KeyboardInterrupt):
        sw.run_sweep(plan, out, log=lambda m: None, plots=False)
    assert fake.calls == ["ideal/antipodal", "camera/antipodal/level_0.5", "camera/antipodal/level_1"]
    stopped = json.loads((out / "sweep.json").read_text())
    assert [m["path"] for m in stopped["missing"]] == ["camera/antipodal/level_0.5", "camera/antipodal/level_1"]
    # not again without --resume; with it, the finished run is kept and the others run
    with pytest.raises(sw.SweepError, match="pass --resume"):
        sw.run_sweep(plan, out, log=lambda m: None, plots=False)
    fake.calls.clear()
    logged = []
    result = sw.run_sweep(plan, out, resume=True, log=logged.append, plots=False)
    assert fake.calls == ["camera/antipodal/level_0.5", "camera/antipodal/level_1"]
    assert any("ideal (level 0 of every factor) / antipodal: finished before" in m for m in logged)
    assert result["complete"] and result["failed"] == []


def test_a_failed_run_is_passed_and_reported(tmp_path, monkeypatch):
    import sbgrasp.trials.runner as runner

    plan = _plan(detectors=("antipodal",), factors=("camera",), levels=(0, 1))
    out = tmp_path / "sweep"
    monkeypatch.setattr(runner, "run_trials", _FakeRunner(plan, out, fail={
        "ideal/antipodal": RuntimeError("every worker died")}))
    result = sw.run_sweep(plan, out, log=lambda m: None, plots=False)
    assert result["failed"] == [{"path": "ideal/antipodal", "error": "every worker died"}]
    p = {x["level"]: x for x in result["points"]}
    assert p[0.0]["status"] == "missing" and p[1.0]["status"] == "complete" and p[1.0].get("vs_level_0") is None


def test_resume_merges_plans(tmp_path, monkeypatch):
    import sbgrasp.trials.runner as runner

    plan = _plan(detectors=("antipodal",), factors=("camera",), levels=(0, 1))
    out = tmp_path / "sweep"
    fake = _FakeRunner(plan, out)
    monkeypatch.setattr(runner, "run_trials", fake)
    sw.run_sweep(plan, out, log=lambda m: None, plots=False)
    more = _plan(detectors=("oracle",), factors=("stereo",), levels=(0, 0.5))
    merged = sw.merge_plans(sw.load_plan(out), more)
    assert merged.specs == ["antipodal", "oracle"] and merged.factors == ["camera", "stereo"]
    assert merged.levels == [0.0, 0.5, 1.0]
    fake.plan, fake.by_dir, fake.calls = merged, {str(out / r.path): r for r in sw.sweep_runs(merged)}, []
    result = sw.run_sweep(more, out, resume=True, log=lambda m: None, plots=False)
    assert "ideal/antipodal" not in fake.calls and "camera/antipodal/level_0.5" in fake.calls
    assert result["complete"] and len(result["points"]) == 2 * 2 * 3
    assert sw.load_plan(out) == merged
    with pytest.raises(sw.SweepError, match="another protocol"):
        sw.merge_plans(merged, sw.make_plan("isolated", resolve_protocol("isolated", None).with_overrides(seed=5),
                                            ["antipodal"], ["camera"], [0, 1], N, load_detectors=False))
    with pytest.raises(sw.SweepError, match="fewer trials"):
        sw.merge_plans(merged, _plan(detectors=("antipodal",), factors=("camera",), levels=(0, 1), limit=N - 1))
    wide = _plan(detectors=("antipodal",), factors=("camera",), levels=(0, 2))
    with pytest.raises(sw.SweepError, match="too high for factor 'gripper'"):
        sw.merge_plans(wide, _plan(detectors=("antipodal",), factors=("gripper",), levels=(0, 1)))


# --------------------------------------------------------------------------- the command line


@pytest.mark.parametrize("argv, fragment", [
    (["--factor", "lighting"], "unknown realism factor 'lighting'; the factors are camera, stereo, execution, "
                               "objects, gripper (or all)"),
    (["--factor", "objects", "--levels", "0", "1.5"], "level 1.5 is too high for factor 'objects'"),
    (["--factor", "camera", "--levels", "0.5", "1"], "the levels must include 0"),
    (["--factor", "camera", "--levels", "0", "-1"], "below 0"),
    (["--factor", "camera", "--levels", "0", "x"], "invalid float value"),
    (["--factor", "camera", "--scenes", "3"], "--scenes applies to clutter sweeps"),
    (["--factor", "camera", "all"], "give --factor all alone"),
])
def test_bad_input_is_one_line_and_exit_2(argv, fragment, tmp_path, capsys):
    from sbgrasp.cli import main

    out = tmp_path / "s"
    assert main(["sweep", "isolated", "--detector", "antipodal", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sbgrasp: error: ") and fragment in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("argv, fragment", [
    (["--detector", "antipodal", "antipodal"], "detector(s) given twice: antipodal"),
    (["--detector", "antipodal", "nosuchdetector"], "unknown detector 'nosuchdetector'"),
    (["--detector", "antipodal", "--protocol", "/nonexistent.json"], "protocol file not found"),
])
def test_bad_detectors_and_protocols_fail_before_any_run(argv, fragment, tmp_path, capsys):
    from sbgrasp.cli import main

    out = tmp_path / "s"
    assert main(["sweep", "isolated", *argv, "--factor", "camera", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sbgrasp: error: ") and fragment in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_missing_arguments_and_used_directories(tmp_path, capsys):
    from sbgrasp.cli import main

    out = tmp_path / "s"
    for argv, fragment in [(["--factor", "camera"], "give --detector"), (["--detector", "oracle"], "give --factor"),
                           (["--detector"], "expected at least one argument")]:
        assert main(["sweep", "isolated", *argv, "--out", str(out)]) == 2
        assert fragment in capsys.readouterr().err
    plan = _plan(detectors=("antipodal",), factors=("camera",), levels=(0, 1))
    _sweep(tmp_path, plan)
    used = str(tmp_path / "sweep")
    assert main(["sweep", "isolated", "--detector", "antipodal", "--factor", "camera", "--out", used]) == 2
    assert "already holds a sweep; pass --resume" in capsys.readouterr().err
    assert main(["sweep", "isolated", "--out", str(tmp_path / "nothing"), "--report-only"]) == 2
    assert "not a sweep directory" in capsys.readouterr().err
    assert main(["sweep", "clutter", "--out", used, "--report-only"]) == 2
    assert "holds a sweep of kind isolated, not clutter" in capsys.readouterr().err
    assert main(["sweep", "isolated", "--out", used, "--report-only", "--trials", "3"]) == 2
    assert "takes no --trials" in capsys.readouterr().err
    (out.parent / "afile").write_text("x")
    assert main(["sweep", "isolated", "--detector", "oracle", "--factor", "camera", "--out",
                 str(out.parent / "afile")]) == 2
    assert "is a file" in capsys.readouterr().err


def test_report_only_rebuilds_the_report(tmp_path, capsys):
    from sbgrasp.cli import main

    plan = _plan(detectors=("antipodal",), factors=("camera",), levels=(0, 0.5, 1))
    out = _sweep(tmp_path, plan)
    assert not (out / "sweep.json").exists()
    assert main(["sweep", "isolated", "--out", str(out), "--report-only"]) == 0
    printed = capsys.readouterr().out
    assert "camera / antipodal: below 80 % from level" in printed
    assert json.loads((out / "sweep.json").read_text())["complete"]
    assert (out / "plots" / "camera.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "![SR against the level of camera, one line per detector](plots/camera.png)" in \
        (out / "report.md").read_text()


def test_combined_sweeps_equal_one_sweep_of_all_their_detectors(tmp_path, capsys):
    from sbgrasp.cli import main

    both = _plan(detectors=("antipodal", "full+obs"))
    whole = sw.build_sweep(_sweep(tmp_path, both), plots=False)
    parts = []
    for det in ("antipodal", "full+obs"):
        part = tmp_path / det
        part.mkdir()
        plan = _plan(detectors=(det,))
        sw.write_plan(part, plan)
        for run in sw.sweep_runs(plan):
            _fake(part, plan, run, _rate(run))
        sw.build_sweep(part, plots=False)
        parts.append(part)
    out = tmp_path / "all"
    assert main(["sweep", "isolated", "--combine", *map(str, parts), "--out", str(out)]) == 0
    got = json.loads((out / "sweep.json").read_text())
    assert [d["spec"] for d in got["detectors"]] == ["antipodal", "full+obs"]
    assert got["combined_from"] == [{"dir": "../antipodal", "detectors": ["antipodal"]},
                                    {"dir": "../full+obs", "detectors": ["full+obs"]}]
    # the figures are those of one sweep of both detectors; each run_dir leads to its run from out
    strip = lambda pts: [{k: v for k, v in p.items() if k != "run_dir"} for p in pts]  # noqa: E731
    assert strip(got["points"]) == strip(whole["points"]) and got["thresholds"] == whole["thresholds"]
    for p in got["points"]:
        assert (out / p["run_dir"] / "config.json").is_file()
    report = (out / "report.md").read_text()
    assert "Combined from the sweeps `../antipodal` (`antipodal`), `../full+obs` (`full+obs`)" in report
    assert "| `antipodal` |" in report and "| `full+obs` |" in report
    assert (out / "plots" / "camera.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    capsys.readouterr()
    # what cannot be combined: a detector twice, other levels, the output among the inputs, run flags
    assert main(["sweep", "isolated", "--combine", str(parts[0]), str(tmp_path / "sweep"), "--out",
                 str(tmp_path / "x")]) == 2
    assert "detector 'antipodal' is in both" in capsys.readouterr().err
    other = tmp_path / "other"
    other.mkdir()
    plan = _plan(detectors=("oracle",), levels=(0, 1))
    sw.write_plan(other, plan)
    for run in sw.sweep_runs(plan):
        _fake(other, plan, run, 0.9)
    sw.build_sweep(other, plots=False)
    assert main(["sweep", "isolated", "--combine", str(parts[0]), str(other), "--out", str(tmp_path / "x")]) == 2
    assert "differ in levels" in capsys.readouterr().err
    assert main(["sweep", "isolated", "--combine", str(parts[0]), str(parts[1]), "--out", str(parts[1])]) == 2
    assert "is one of the sweeps combined" in capsys.readouterr().err
    assert main(["sweep", "clutter", "--combine", *map(str, parts), "--out", str(tmp_path / "x")]) == 2
    assert "of kind isolated, not clutter" in capsys.readouterr().err
    assert main(["sweep", "isolated", "--combine", *map(str, parts), "--out", str(tmp_path / "x"), "--resume"]) == 2
    assert "takes no --resume" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_combine_with_supersede_takes_a_rerun_detector_from_the_last_sweep(tmp_path, capsys):
    from sbgrasp.cli import main

    first = sw.build_sweep(_sweep(tmp_path, _plan(detectors=("antipodal", "full+obs"))), plots=False)
    rerun = tmp_path / "rerun"
    rerun.mkdir()
    plan = _plan(detectors=("full+obs",))
    sw.write_plan(rerun, plan)
    for run in sw.sweep_runs(plan):
        _fake(rerun, plan, run, 0.3)  # a re-run whose figures differ from the first sweep's
    again = sw.build_sweep(rerun, plots=False)
    out = tmp_path / "all"
    assert main(["sweep", "isolated", "--combine", str(tmp_path / "sweep"), str(rerun), "--out", str(out)]) == 2
    assert "--supersede takes it from the last sweep given" in capsys.readouterr().err
    assert main(["sweep", "isolated", "--combine", str(tmp_path / "sweep"), str(rerun), "--out", str(out),
                 "--supersede"]) == 0
    got = json.loads((out / "sweep.json").read_text())
    assert [d["spec"] for d in got["detectors"]] == ["antipodal", "full+obs"]
    assert got["combined_from"] == [{"dir": "../sweep", "detectors": ["antipodal"]},
                                    {"dir": "../rerun", "detectors": ["full+obs"],
                                     "superseded": {"full+obs": ["../sweep"]}}]
    strip = lambda pts: [{k: v for k, v in p.items() if k != "run_dir"} for p in pts]  # noqa: E731
    want = [p for p in first["points"] if p["detector"] == "antipodal"] + again["points"]
    key = lambda p: (p["factor"], p["detector"], p["level"])  # noqa: E731
    assert sorted(strip(got["points"]), key=key) == sorted(strip(want), key=key)
    assert all(p["run_dir"].startswith("../rerun/") for p in got["points"] if p["detector"] == "full+obs")
    assert "(re-runs, replacing `full+obs` of `../sweep`)" in (out / "report.md").read_text()
    # a sweep with nothing left to give is refused, and --supersede needs --combine
    assert main(["sweep", "isolated", "--combine", str(rerun), str(tmp_path / "sweep"), str(rerun), "--out",
                 str(tmp_path / "y"), "--supersede"]) == 2
    assert "is taken from a later sweep" in capsys.readouterr().err
    assert main(["sweep", "isolated", "--out", str(rerun), "--report-only", "--supersede"]) == 2
    assert "--supersede applies to --combine" in capsys.readouterr().err

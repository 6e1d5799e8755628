"""The trial runner: results files, oracle vs antipodal, worker-count invariance, resume, crashes, videos."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sbgrasp.trials.protocol import Protocol, trial_list, trial_seed
from sbgrasp.trials.results import load_run
from sbgrasp.trials.runner import RunOptions, run_trials

REPO = Path(__file__).resolve().parents[1]


def _isolated(objects, poses=1, **kw):
    return Protocol(name="test_isolated", kind="isolated", seed=7, objects=tuple(objects), poses_per_object=poses, **kw)


@pytest.fixture(scope="module")
def gss():
    from sbgrasp.catalogue import load_catalogue

    cat = load_catalogue()
    return [i.name for i in cat.select(scale_classes=("GSS",), canonical_only=True)]


def test_trial_seeds_depend_on_protocol_seed_and_index_only(gss):
    from sbgrasp.catalogue import load_catalogue

    p = _isolated(gss[:3], poses=2)
    a = trial_list(p, load_catalogue())
    b = trial_list(p.with_overrides(objects=tuple(reversed(gss[:3]))), load_catalogue())
    assert [s.seed for s in a] == [trial_seed(7, i) for i in range(6)]
    assert [(s.object_name, s.pose_index) for s in a] == [(s.object_name, s.pose_index) for s in b]


def test_results_files_and_summary(tmp_path, gss):
    out = tmp_path / "run"
    summary = run_trials(_isolated(gss[:2]), "oracle", RunOptions(out_dir=str(out), progress=False))
    for f in ("config.json", "attempts.jsonl", "trials.jsonl", "summary.json", "report.md", "report.html"):
        assert (out / f).is_file(), f
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env"]["cell"]["physics"]["dt_s"] > 0 and cfg["detector"]["privileged"] is True
    # the worker's floating point is portable and recorded (sbgrasp.core.numerics)
    num = cfg["numerics"]
    assert num["portable"] is True and num["numpy"] == np.__version__ and num["pybullet_api"] > 0
    assert "X86_V4" in num["env"]["NPY_DISABLE_CPU_FEATURES"] and num["env"]["ATEN_CPU_CAPABILITY"] == "avx2"
    from sbgrasp.core.numerics import AVX512_TARGETS

    assert num["numpy_simd"] not in AVX512_TARGETS
    rows = [json.loads(line) for line in (out / "attempts.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and {"trial", "seed", "outcome", "success", "grasp", "timings_s"} <= set(rows[0])
    assert summary["attempts"] == 2 and 0.0 <= summary["sr"] <= 1.0
    assert len(summary["sr_ci95"]) == 2


@pytest.mark.slow
def test_config_records_the_learned_detectors_effective_settings(tmp_path, gss):
    """Keywords left at their defaults are recorded too, with the weights' hashes."""
    from sbgrasp.detectors.learned import UPRIGHT_POWER

    out = tmp_path / "run"
    run_trials(_isolated(gss[:1]), "baseline", RunOptions(out_dir=str(out), progress=False, report=False,
                                                          detector_kwargs={"seed": 3}))
    det = json.loads((out / "config.json").read_text())["detector"]
    assert det["kwargs"] == {"seed": 3}
    st = det["settings"]
    assert st["seed"] == 3 and st["upright_power"] == UPRIGHT_POWER and st["fit_width"] == "center"
    assert st["weights"]["path"] == "sbgrasp/weights/baseline_cpu.pt" and len(st["weights"]["sha256"]) == 16


def test_oracle_beats_antipodal_on_same_seeds(tmp_path, gss):
    # clutter, where occlusion hurts the single-view sampler most (on 12 isolated GSS trials the two
    # tie at 10/12: measured)
    from sbgrasp.trials.protocol import resolve_protocol

    proto = resolve_protocol("clutter").with_overrides(scenes=2)
    s_o = run_trials(proto, "oracle", RunOptions(out_dir=str(tmp_path / "o"), progress=False, workers=2))
    s_a = run_trials(proto, "antipodal", RunOptions(out_dir=str(tmp_path / "a"), progress=False, workers=2))
    seeds_o = [t["seed"] for t in load_run(tmp_path / "o").trials]
    seeds_a = [t["seed"] for t in load_run(tmp_path / "a").trials]
    assert sorted(seeds_o) == sorted(seeds_a)
    assert s_o["sr"] > s_a["sr"]
    # the sampler's Open3D import ran beside the environment's build, and its time is recorded
    startup = json.loads((tmp_path / "a" / "config.json").read_text())["startup_s"]
    assert startup["warm_up"] > 0 and "warm_up" not in json.loads((tmp_path / "o" / "config.json").read_text())[
        "startup_s"]


def test_a_detectors_warm_up_runs_in_a_thread_and_its_errors_wait_for_detect():
    import threading

    from sbgrasp.trials.backends import _warm_up_in_background

    class Holder:  # a worker's detector: the loaded one under _det (a wrapper's under .inner)
        def __init__(self, det):
            self._det = det

    seen = []

    class Warm:
        def warm_up(self):
            seen.append(threading.current_thread().name)

    class Failing:
        def warm_up(self):
            raise ImportError("no such module")

    class Wrapper:
        def __init__(self, inner):
            self.inner = inner

    for det in (Warm(), Wrapper(Warm())):
        t = _warm_up_in_background(Holder(det))
        t.join()
        assert t.seconds is not None
    assert seen == ["sbgrasp-warm-up", "sbgrasp-warm-up"]
    t = _warm_up_in_background(Holder(Failing()))
    t.join()
    assert t.seconds is not None                          # finished; the error is detect's to raise
    assert _warm_up_in_background(Holder(object())) is None and _warm_up_in_background(Holder(None)) is None


def _figures(summary):
    keys = ("attempts", "successes", "sr", "objects_placed", "objects_removed", "scr", "per_outcome", "per_object")
    return {k: summary.get(k) for k in keys}


def test_same_summary_for_one_and_two_workers(tmp_path, gss):
    """Scenes of different sizes: with 2 workers they are handed out largest first, with 1 in the
    protocol's order; the figures are the same."""
    from sbgrasp.sim.scenes import clutter_object_count
    from sbgrasp.trials.protocol import trial_list

    proto = Protocol(name="test_clutter", kind="clutter", seed=1, scenes=3, num_objects=(2, 3), max_attempts=2)
    sizes = [clutter_object_count(s.seed, proto.num_objects) for s in trial_list(proto, None)]
    assert len(set(sizes)) == 2 and sizes != sorted(sizes, reverse=True)  # the order changes with 2 workers
    s1 = run_trials(proto, "oracle", RunOptions(out_dir=str(tmp_path / "w1"), progress=False, workers=1,
                                                report=False))
    s2 = run_trials(proto, "oracle", RunOptions(out_dir=str(tmp_path / "w2"), progress=False, workers=2,
                                                report=False))
    assert _figures(s1) == _figures(s2)
    assert s1["objects_placed"] == sum(sizes)


def test_dispatch_order_hands_out_large_scenes_first():
    from sbgrasp.sim.scenes import clutter_object_count
    from sbgrasp.trials.protocol import trial_list
    from sbgrasp.trials.runner import _dispatch_order

    class Pool:
        workers = 2

    proto = Protocol(name="c", kind="clutter", seed=5, scenes=12, num_objects=(3, 6))
    specs = trial_list(proto, None)
    order = _dispatch_order(specs, proto, Pool())
    sizes = [clutter_object_count(s.seed, proto.num_objects) for s in order]
    assert sizes == sorted(sizes, reverse=True) and sorted(s.index for s in order) == list(range(12))
    assert _dispatch_order(specs, proto, None) == specs  # one worker (or inline): the protocol's order
    iso = _isolated(["a", "b"])
    assert _dispatch_order(specs, iso, Pool()) == specs


def test_crashing_detector_is_isolated_and_retried(tmp_path, gss):
    out = tmp_path / "crash"
    summary = run_trials(_isolated(gss[:3]), "tests.crashing_detectors:SegfaultOnTrialOne",
                         RunOptions(out_dir=str(out), progress=False, workers=2, report=False))
    run = load_run(out)
    by_trial = {t["trial"]: t for t in run.trials}
    assert by_trial[1]["status"] == "error" and "died" in by_trial[1]["error"] and by_trial[1]["retries"] == 1
    assert by_trial[0]["status"] == "done" and by_trial[2]["status"] == "done"
    assert summary["trials_errored"] == 1 and summary["attempts"] == 2


def test_raising_detector_recorded_as_error(tmp_path, gss):
    out = tmp_path / "raise"
    run_trials(_isolated(gss[:2]), "tests.crashing_detectors:RaiseOnTrialZero",
               RunOptions(out_dir=str(out), progress=False, workers=1, report=False))
    t0 = [t for t in load_run(out).trials if t["trial"] == 0][0]
    assert t0["status"] == "error" and "exploded on purpose" in t0["error"]


def test_resume_after_kill_loses_and_duplicates_nothing(tmp_path, gss):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "sbgrasp.cli", "trials", "isolated", "--detector", "tests.crashing_detectors:SlowOracle",
           "--out", str(out), "--objects", *gss[:4], "--no-report"]
    env = dict(os.environ, SBGRASP_TEST_DELAY_S="2.0", PYTHONPATH=str(REPO))
    proto_file = tmp_path / "p.json"
    proto_file.write_text(json.dumps(_isolated(gss[:4]).to_dict()))
    cmd += ["--protocol", str(proto_file)]
    proc = subprocess.Popen(cmd, env=env, cwd=REPO, start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline:
        time.sleep(0.5)
        tr = out / "trials.jsonl"
        if tr.exists() and len(tr.read_text().splitlines()) >= 1:
            break
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = load_run(out, warn=False)
    assert 1 <= len(before.trials) < 4
    done_before = {t["trial"] for t in before.trials}
    subprocess.run(cmd[:-2] + ["--protocol", str(proto_file), "--resume"], env=dict(env, SBGRASP_TEST_DELAY_S="0"),
                   cwd=REPO, check=True, timeout=600)
    after = load_run(out)
    idx = [t["trial"] for t in after.trials]
    assert sorted(idx) == [0, 1, 2, 3] and len(idx) == len(set(idx))
    assert done_before <= set(idx)
    assert len(after.attempts) == 4


def test_video_mp4_decodes(tmp_path, gss):
    import imageio_ffmpeg

    out = tmp_path / "vid"
    run_trials(_isolated(gss[:1]), "oracle", RunOptions(out_dir=str(out), progress=False, video="all",
                                                        report=True))
    trial = load_run(out).trials[0]
    path = Path(trial["video"])
    assert path.is_file() and path.stat().st_size < 2_000_000
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = reader.__next__()
    frames = [np.frombuffer(f, np.uint8) for f in reader]
    assert meta["size"] == (320, 240)
    assert len(frames) == trial["video_frames"] >= 10
    assert all(f.size == 320 * 240 * 3 for f in frames)
    assert "trial0000.mp4" in (out / "report.md").read_text()


def test_resume_with_more_trials_records_the_new_count_and_counts_finished_trials(tmp_path, gss, monkeypatch):
    """--resume with a larger --trials extends the run: config.json says how many trials were asked
    for now, and the progress bar starts from the finished trials' attempts (not from zero)."""
    import sbgrasp.trials.runner as runner

    monkeypatch.setenv("SBGRASP_INLINE", "1")
    out = tmp_path / "extend"
    proto = _isolated(gss[:2])
    det = "tests.crashing_detectors:empty_detector"  # no grasp: one quick no_grasp attempt per trial
    run_trials(proto, det, RunOptions(out_dir=str(out), limit=1, progress=False, report=False))
    assert json.loads((out / "config.json").read_text())["trials_requested"] == 1
    with pytest.raises(FileExistsError, match="--resume"):
        run_trials(proto, det, RunOptions(out_dir=str(out), limit=2, progress=False, report=False))

    seen = {}

    class Recording(runner._Progress):
        def __init__(self, total, done, kind, enabled=True, finished=None):
            seen.update(total=total, done=done, finished=finished)
            super().__init__(total, done, kind, enabled=False, finished=finished)
            seen["progress"] = self

    monkeypatch.setattr(runner, "_Progress", Recording)
    summary = run_trials(proto, det, RunOptions(out_dir=str(out), limit=2, resume=True, progress=True, report=False))
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["trials_requested"] == 2
    assert cfg["resumes"][-1]["trials_finished_before"] == 1 and cfg["resumes"][-1]["trials_requested"] == 2
    assert seen["total"] == 2 and seen["done"] == 1
    assert seen["finished"]["attempts"] == 1 and seen["finished"]["successes"] == 0
    assert seen["progress"].attempts == 2  # the finished trial's attempt plus the resumed one's
    assert summary["trials"] == 2 and summary["attempts"] == 2


def test_run_options_are_checked_before_any_work(tmp_path, gss):
    for kw, match in (({"limit": -3}, "limit"), ({"limit": 0}, "limit"), ({"workers": 0}, "workers")):
        with pytest.raises(ValueError, match=match):
            run_trials(_isolated(gss[:1]), "oracle", RunOptions(out_dir=str(tmp_path / "x"), progress=False, **kw))
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(FileExistsError, match="is a file"):
        run_trials(_isolated(gss[:1]), "oracle", RunOptions(out_dir=str(f), progress=False))
    with pytest.raises(NotADirectoryError, match="is a file"):
        run_trials(_isolated(gss[:1]), "oracle", RunOptions(out_dir=str(f / "sub"), progress=False))
    assert not (tmp_path / "x").exists()


def test_resume_on_a_machine_that_rounds_differently_warns_and_records_it(tmp_path, gss, capsys):
    """The part of a run resumed elsewhere records its numerics; a mismatch with the run's own is
    said on stderr (scenes may settle differently there)."""
    out = tmp_path / "moved"
    proto = _isolated(gss[:2])
    det = "tests.crashing_detectors:empty_detector"
    run_trials(proto, det, RunOptions(out_dir=str(out), limit=1, progress=False, report=False))
    cfg = json.loads((out / "config.json").read_text())
    cfg["numerics"] = {**cfg["numerics"], "numpy_simd": "SOME_OTHER_CPU"}  # as if written elsewhere
    (out / "config.json").write_text(json.dumps(cfg))
    capsys.readouterr()
    run_trials(proto, det, RunOptions(out_dir=str(out), limit=2, resume=True, progress=False, report=False))
    err = capsys.readouterr().err
    assert "floating point differs" in err and "SOME_OTHER_CPU" in err
    resumed = json.loads((out / "config.json").read_text())["resumes"][-1]
    assert resumed["numerics"]["numpy_simd"] != "SOME_OTHER_CPU"


def test_a_resume_with_other_detector_settings_is_refused_by_name():
    """``detector_setting_changes``: keywords, shared settings, the weights' sha256 and, for a
    learned detector, the can steps a run made before them ran without."""
    from sbgrasp.trials.runner import detector_setting_changes

    old = {"name": "baseline", "kwargs": {}, "settings": {"upright_power": 8.0, "weights": {"path": "a", "sha256": "x"}}}
    same = {"name": "baseline", "kwargs": {}, "settings": {"upright_power": 8.0, "weights": {"path": "b", "sha256": "x"},
                                                          "centre_closing": False, "snap_upright_deg": 0.0,
                                                          "top_anchor": False}}
    assert detector_setting_changes(old, same) == []
    now = {**same, "settings": {**same["settings"], "centre_closing": True, "top_anchor": "deep"}}
    assert detector_setting_changes(old, now) == ["centre_closing: False -> True", "top_anchor: False -> 'deep'"]
    moved = {**same, "settings": {**same["settings"], "weights": {"path": "a", "sha256": "y"}}}
    assert detector_setting_changes(old, moved) == ["weights: 'x' -> 'y'"]
    kw = {**same, "kwargs": {"upright_power": 0.0}, "settings": {**same["settings"], "upright_power": 0.0}}
    assert detector_setting_changes(old, kw) == ["upright_power: '<not passed>' -> 0.0"]
    assert detector_setting_changes({"name": "antipodal"}, {"name": "antipodal", "kwargs": {}}) == []
    # the defaults passed explicitly change nothing: the run made before the can steps ran them off
    explicit = {**same, "kwargs": {"upright_power": 8.0, "centre_closing": False, "snap_upright_deg": 0.0,
                                   "top_anchor": False}}
    assert detector_setting_changes(old, explicit) == []
    assert detector_setting_changes(old, {**explicit, "settings": {**explicit["settings"], "top_anchor": "deep"},
                                          "kwargs": {**explicit["kwargs"], "top_anchor": "deep"}}) == [
        "top_anchor: '<not passed>' -> 'deep'"]
    # a run with the can steps on, made before thin_part_precedence existed, ran without it; one with
    # every step off is unchanged by it (it acts on moved hands only)
    steps = {"centre_closing": True, "snap_upright_deg": 10.0, "top_anchor": "deep"}
    before = {**same, "settings": {**same["settings"], **steps}}
    after = {**same, "settings": {**same["settings"], **steps, "thin_part_precedence": True}}
    assert detector_setting_changes(before, after) == ["thin_part_precedence: False -> True"]
    assert detector_setting_changes(same, {**same, "settings": {**same["settings"], "thin_part_precedence": True}}) == []
    plugin = detector_setting_changes({"name": "antipodal", "kwargs": {"top_k": 5}}, {"name": "antipodal", "kwargs": {}})
    assert plugin == ["top_k: 5 -> '<not passed>'"]   # no settings recorded: the keywords decide


def test_resuming_a_run_with_other_detector_settings_raises_before_any_trial(tmp_path):
    """A run made with one setting is not continued with another (here a keyword of a plugin)."""
    import json

    from sbgrasp.trials.protocol import resolve_protocol

    out = tmp_path / "run"
    out.mkdir()
    proto = resolve_protocol("isolated")
    (out / "config.json").write_text(json.dumps({
        "protocol": proto.to_dict(),
        "detector": {"name": "antipodal", "kwargs": {"top_k": 5}, "privileged": False}}))
    with pytest.raises(ValueError, match="other settings"):
        run_trials(proto, "antipodal", RunOptions(out_dir=str(out), resume=True, limit=1, report=False, progress=False))


def test_source_state_ignores_the_tables_an_experiment_run_renders(tmp_path):
    """A checkout whose only changes are documentation or rendered tables is not dirty; a changed
    module is. (``experiments run`` renders its tables into the checkout after its runs.)"""
    import shutil

    import sbgrasp.trials.runner as runner

    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    repo = tmp_path / "repo"
    (repo / "sbgrasp" / "trials").mkdir(parents=True)
    (repo / "docs" / "results").mkdir(parents=True)
    fake = repo / "sbgrasp" / "trials" / "runner.py"
    fake.write_text("x = 1\n")
    (repo / "docs" / "results" / "table.md").write_text("a\n")
    (repo / "README.md").write_text("a\n")
    git = ["git", "-C", str(repo), "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run(git + ["init", "-q"], check=True)
    subprocess.run(git + ["add", "-A"], check=True)
    subprocess.run(git + ["commit", "-qm", "x"], check=True)
    here = Path(runner.__file__)
    try:
        runner.__file__ = str(fake)
        assert runner.source_state()["dirty"] is False
        (repo / "docs" / "results" / "table.md").write_text("b\n")
        (repo / "README.md").write_text("b\n")
        assert runner.source_state()["dirty"] is False
        fake.write_text("x = 2\n")
        assert runner.source_state()["dirty"] is True
    finally:
        runner.__file__ = str(here)


def test_a_failed_trial_is_reported_without_a_progress_bar(capsys, monkeypatch):
    """Where no bar is shown (not a terminal, SBGRASP_PROGRESS unset) tqdm is not used, and a failed
    trial still gets its one line; with progress off, nothing."""
    from types import SimpleNamespace

    from sbgrasp.trials.runner import _Progress

    monkeypatch.delenv("SBGRASP_PROGRESS", raising=False)
    progress = _Progress(3, 0, "isolated", enabled=True)
    assert progress.bar is None
    progress.error(SimpleNamespace(index=2), "Traceback ...\nValueError: bad grasp")
    assert capsys.readouterr().out == "trial 2 failed: ValueError: bad grasp\n"
    _Progress(3, 0, "isolated", enabled=False).error(SimpleNamespace(index=2), "x")
    assert capsys.readouterr().out == ""

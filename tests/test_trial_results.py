"""Results files (write, tolerant load, resume) and run summaries, on synthetic run directories."""

from __future__ import annotations

import json
import os
import random

import numpy as np
import pytest

from sbgrasp.trials.results import (
    ATTEMPTS_FILE,
    CONFIG_FILE,
    TRIALS_FILE,
    ResultsWriter,
    RunFormatError,
    RunFormatWarning,
    finished_trials,
    load_run,
    prepare_resume,
)
from sbgrasp.trials.summary import summarize, write_summary
from synthetic_runs import write_synthetic_run

TIMINGS = {"detect": 0.1, "render": 0.05, "ik": 0.01, "motion": 0.5, "grip": 0.2, "lift": 0.3, "physics": 0.2}


def config(kind="clutter", **protocol):
    return {"protocol": {"name": f"test_{kind}", "kind": kind, "seed": 0, **protocol},
            "detector": {"name": "det"}, "env": {"cell": {"physics": {"dt_s": 1 / 240, "solver_iterations": 100}}},
            "sbgrasp_version": "test", "started": "2024-05-01T12:00:00"}


def attempt(trial, i, outcome, target=None, cls=None, seed=None, kind="clutter", timings=None):
    ok = outcome == "success"
    return {"trial": trial, "seed": trial + 100 if seed is None else seed, "kind": kind, "attempt": i,
            "target_object": target, "scale_class": cls, "outcome": outcome, "success": ok,
            "lifted_object": target if ok else None, "grasp": None if target is None else [0.0] * 17,
            "grasp_width_m": None if target is None else 0.05, "timings_s": dict(timings or TIMINGS),
            "sim_time_s": 4.0}


def trial_row(trial, placed, removed, n_att, n_succ, status="done", seed=None, kind="clutter", wall=10.0):
    return {"trial": trial, "seed": trial + 100 if seed is None else seed, "kind": kind, "status": status,
            "error": None if status == "done" else "RuntimeError: boom", "retries": 0,
            "objects": list(placed), "objects_placed": len(placed), "removed": list(removed),
            "objects_removed": len(removed), "attempts": n_att, "successes": n_succ, "wall_s": wall,
            "pose_index": None}


def hand_built_clutter(run_dir):
    """Two done scenes, one errored scene and one unfinished scene (leftover attempts)."""
    w = ResultsWriter(run_dir)
    w.write_config(config("clutter"))
    # scene 0: 5 placed, 4 removed in 6 attempts
    s0 = [("fork", "GSS", "success"), ("key", "GSS", "slipped"), ("key", "GSS", "success"),
          ("mug", "GDS", "success"), (None, None, "no_grasp"), ("dice", "GSS", "success")]
    for i, (t, c, o) in enumerate(s0):
        w.append_attempt(attempt(0, i, o, t, c))
    w.append_trial(trial_row(0, ["fork", "key", "mug", "dice", "spoon"], ["fork", "key", "mug", "dice"], 6, 4))
    # scene 1: 6 placed, all removed in 7 attempts
    s1 = [("spoon", "GSS", "empty"), ("spoon", "GSS", "success"), ("banana", "GDS", "success"),
          ("mug", "GDS", "success"), ("box", "large", "success"), ("fork", "GSS", "success"),
          ("key", "GSS", "success")]
    for i, (t, c, o) in enumerate(s1):
        w.append_attempt(attempt(1, i, o, t, c))
    w.append_trial(trial_row(1, ["spoon", "banana", "mug", "box", "fork", "key"],
                             ["spoon", "banana", "mug", "box", "fork", "key"], 7, 6, wall=20.0))
    # scene 2: errored after one (failed) attempt -> excluded
    w.append_attempt(attempt(2, 0, "collision", "fork", "GSS"))
    w.append_trial(trial_row(2, ["fork", "key", "mug", "dice", "spoon"], [], 1, 0, status="error"))
    # scene 3: killed mid-trial -> two leftover attempts, no trial row
    w.append_attempt(attempt(3, 0, "success", "fork", "GSS"))
    w.append_attempt(attempt(3, 1, "success", "key", "GSS"))
    return run_dir


# ----------------------------------------------------------------------------- writer / loader


def test_roundtrip_and_numpy_values(tmp_path):
    w = ResultsWriter(tmp_path / "run")
    cfg = config("isolated")
    cfg["env"]["array"] = np.arange(3)
    w.write_config(cfg)
    rec = attempt(0, 0, "success", "fork", "GSS", kind="isolated")
    rec["grasp"] = np.linspace(0, 1, 17)
    rec["grasp_width_m"] = np.float32(0.04)
    rec["trial"] = np.int64(0)
    w.append_attempt(rec)
    w.append_trial(trial_row(0, ["fork"], ["fork"], 1, 1, kind="isolated"))
    run = load_run(tmp_path / "run")
    assert run.config["env"]["array"] == [0, 1, 2]
    assert len(run.attempts) == 1 and len(run.trials) == 1 and run.leftovers == 0
    assert run.attempts[0]["grasp"][-1] == 1.0 and run.attempts[0]["grasp_width_m"] == pytest.approx(0.04)
    assert run.kind == "isolated" and run.detector_name == "det" and run.protocol_name == "test_isolated"
    for name in (ATTEMPTS_FILE, TRIALS_FILE):
        lines = (tmp_path / "run" / name).read_text().splitlines()
        assert len(lines) == 1 and json.loads(lines[0])


def test_writer_rejects_bad_records(tmp_path):
    w = ResultsWriter(tmp_path)
    with pytest.raises(ValueError, match="outcome"):
        w.append_attempt(attempt(0, 0, "exploded"))
    bad = attempt(0, 0, "empty")
    bad["success"] = True
    with pytest.raises(ValueError, match="contradicts"):
        w.append_attempt(bad)
    with pytest.raises(ValueError, match="missing"):
        w.append_trial({"trial": 0})
    with pytest.raises(ValueError, match="status"):
        w.append_trial({**trial_row(0, [], [], 0, 0), "status": "running"})
    assert not (tmp_path / ATTEMPTS_FILE).exists()


def test_missing_or_corrupt_config(tmp_path):
    with pytest.raises(RunFormatError, match="does not exist"):
        load_run(tmp_path / "nope")
    (tmp_path / "r").mkdir()
    with pytest.raises(RunFormatError, match="no config.json"):
        load_run(tmp_path / "r")
    (tmp_path / "r" / CONFIG_FILE).write_text('{"protocol": {"name": ')
    with pytest.raises(RunFormatError, match="corrupt"):
        load_run(tmp_path / "r")
    (tmp_path / "r" / CONFIG_FILE).write_text('[1, 2]')
    with pytest.raises(RunFormatError, match="JSON object"):
        load_run(tmp_path / "r")
    (tmp_path / "r" / CONFIG_FILE).write_text('{"detector": {"name": "x"}}')
    with pytest.raises(RunFormatError, match="protocol"):
        load_run(tmp_path / "r")
    assert issubclass(RunFormatError, ValueError)


def test_run_that_just_started(tmp_path):
    ResultsWriter(tmp_path).write_config(config())
    run = load_run(tmp_path)
    assert run.trials == [] and run.attempts == []
    assert finished_trials(tmp_path) == set()
    s = summarize(run)
    assert s["trials"] == 0 and s["sr"] is None and s["scr"] is None and s["sr_ci95"] == [0.0, 1.0]


def test_truncated_last_line_is_skipped_with_warning(tmp_path):
    run_dir = hand_built_clutter(tmp_path / "run")
    with open(run_dir / TRIALS_FILE, "ab") as fh:  # a writer killed mid-line
        fh.write(b'{"trial": 3, "seed": 103, "kind": "clu')
    with pytest.warns(RunFormatWarning, match="truncated"):
        run = load_run(run_dir)
    assert [t["trial"] for t in run.trials] == [0, 1, 2]
    assert run.skipped_lines == 1 and any("truncated" in w for w in run.warnings)
    # a writer reopened on that file ends the cut line first, so the next record is intact
    w = ResultsWriter(run_dir)
    w.append_trial(trial_row(3, ["fork", "key"], ["fork", "key"], 2, 2))
    with pytest.warns(RunFormatWarning):
        run = load_run(run_dir)
    assert [t["trial"] for t in run.trials] == [0, 1, 2, 3]
    assert run.leftovers == 0 and len([a for a in run.attempts if a["trial"] == 3]) == 2


def test_leftovers_ignored_and_pruned_by_prepare_resume(tmp_path):
    run_dir = hand_built_clutter(tmp_path / "run")
    with pytest.warns(RunFormatWarning, match="unfinished"):
        run = load_run(run_dir)
    assert run.leftovers == 2
    assert {a["trial"] for a in run.attempts} == {0, 1, 2}
    assert finished_trials(run_dir) == {0, 1, 2}
    assert finished_trials(run_dir, include_errors=False) == {0, 1}

    before = (run_dir / ATTEMPTS_FILE).read_text().splitlines()
    assert prepare_resume(run_dir) == {0, 1, 2}
    after = (run_dir / ATTEMPTS_FILE).read_text().splitlines()
    assert len(after) == len(before) - 2
    assert after == [line for line in before if json.loads(line)["trial"] != 3]  # kept rows untouched
    assert not [p for p in os.listdir(run_dir) if p.endswith(".tmp")]
    run = load_run(run_dir)  # no warnings left
    assert run.leftovers == 0 and run.warnings == []

    # idempotent, and a clean file is not rewritten
    ino = os.stat(run_dir / ATTEMPTS_FILE).st_ino
    assert prepare_resume(run_dir) == {0, 1, 2}
    assert os.stat(run_dir / ATTEMPTS_FILE).st_ino == ino

    # the resumed trial 3 is appended as usual
    w = ResultsWriter(run_dir)
    w.append_attempt(attempt(3, 0, "success", "fork", "GSS"))
    w.append_trial(trial_row(3, ["fork"], ["fork"], 1, 1))
    assert load_run(run_dir).leftovers == 0 and finished_trials(run_dir) == {0, 1, 2, 3}


def test_prepare_resume_repairs_truncated_lines_and_can_retry_errors(tmp_path):
    run_dir = hand_built_clutter(tmp_path / "run")
    with open(run_dir / ATTEMPTS_FILE, "ab") as fh:
        fh.write(b'{"trial": 3, "attempt": 2, "outc')
    with open(run_dir / TRIALS_FILE, "ab") as fh:
        fh.write(b'{"trial": 3, "se')
    assert prepare_resume(run_dir, retry_errors=True) == {0, 1}
    run = load_run(run_dir)
    assert run.warnings == [] and {t["trial"] for t in run.trials} == {0, 1}
    assert {a["trial"] for a in run.attempts} == {0, 1}
    assert (run_dir / TRIALS_FILE).read_bytes().endswith(b"\n")
    with pytest.raises(RunFormatError):
        prepare_resume(tmp_path / "missing")


def test_duplicate_rows_keep_the_last(tmp_path):
    w = ResultsWriter(tmp_path)
    w.write_config(config())
    w.append_attempt(attempt(0, 0, "empty", "fork", "GSS"))
    w.append_attempt(attempt(0, 0, "success", "fork", "GSS"))  # re-run without prepare_resume
    w.append_trial(trial_row(0, ["fork"], ["fork"], 1, 1))
    w.append_trial(trial_row(1, [], [], 0, 0, status="error"))
    w.append_trial(trial_row(1, ["key"], [], 0, 0))
    with pytest.warns(RunFormatWarning) as record:
        run = load_run(tmp_path)
    assert any("record no retries" in str(r.message) for r in record)
    assert len(run.attempts) == 1 and run.attempts[0]["outcome"] == "success" and run.superseded == 1
    assert any("trial 1 recorded twice" in m for m in run.warnings)
    assert run.trials[1]["status"] == "done"


def test_retried_trial_counts_its_final_try_only(tmp_path):
    """A worker crash after three attempts, then a retry that succeeds at its second attempt."""
    w = ResultsWriter(tmp_path)
    w.write_config(config())
    w.append_attempt(attempt(0, 0, "success", "fork", "GSS"))
    for i, o in enumerate(["empty", "slipped", "collision"]):  # crashed try of trial 1
        w.append_attempt(attempt(1, i, o, "key", "GSS"))
    w.append_attempt(attempt(2, 0, "success", "dice", "GSS"))  # another worker's trial, interleaved
    w.append_trial(trial_row(0, ["fork"], ["fork"], 1, 1))
    for i, o in enumerate(["empty", "success"]):  # the retry of trial 1
        w.append_attempt(attempt(1, i, o, "key", "GSS"))
    w.append_trial({**trial_row(1, ["key"], ["key"], 2, 1), "retries": 1})
    w.append_trial(trial_row(2, ["dice"], ["dice"], 1, 1))
    run = load_run(tmp_path)
    assert run.superseded == 3 and run.warnings == []
    assert [(a["trial"], a["attempt"], a["outcome"]) for a in run.attempts] == [
        (0, 0, "success"), (1, 0, "empty"), (1, 1, "success"), (2, 0, "success")]
    s = summarize(run)
    assert (s["attempts"], s["successes"], s["retries"]) == (4, 3, 1)


# ----------------------------------------------------------------------------- summary


def test_summary_figures_on_hand_built_clutter(tmp_path):
    run_dir = hand_built_clutter(tmp_path / "run")
    s = summarize(load_run(run_dir, warn=False))
    assert s["kind"] == "clutter" and s["protocol"] == "test_clutter" and s["detector"] == "det"
    assert s["trials"] == 2 and s["trials_errored"] == 1 and s["trials_finished"] == 3
    assert s["errors"] == [{"trial": 2, "seed": 102, "error": "RuntimeError: boom"}]
    assert s["leftover_attempts"] == 2 and s["attempts_in_errored_trials"] == 1
    assert (s["attempts"], s["successes"]) == (13, 10)
    assert s["sr"] == pytest.approx(10 / 13)
    assert s["sr_ci95"] == pytest.approx([0.4974, 0.9182], abs=1e-4)
    assert (s["objects_placed"], s["objects_removed"]) == (11, 10)
    assert s["scr"] == pytest.approx(10 / 11)
    assert s["scr_scene_mean"] == pytest.approx((4 / 5 + 6 / 6) / 2)
    assert s["scenes_cleared"] == 1
    lo, hi = s["scr_ci95"]
    assert lo < 10 / 11 < hi and hi <= 1.0
    assert s["per_outcome"] == {"success": 10, "no_grasp": 1, "unreachable": 0, "collision": 0, "empty": 1,
                                "slipped": 1, "wrong_object": 0, "physics_error": 0}
    gss = s["per_scale_class"]["GSS"]
    assert (gss["attempts"], gss["successes"]) == (8, 6) and gss["sr"] == pytest.approx(0.75)
    assert list(s["per_scale_class"]) == ["GSS", "GDS", "large"]
    assert s["per_scale_class"]["GDS"]["sr"] == 1.0 and s["per_scale_class"]["large"]["attempts"] == 1
    key = s["per_object"]["key"]
    # leaf by leaf: pytest.approx() refuses nested containers (pytest 9.2)
    assert set(key) == {"attempts", "successes", "sr", "sr_ci95", "scale_class"}
    assert (key["attempts"], key["successes"], key["scale_class"]) == (3, 2, "GSS")
    assert key["sr"] == pytest.approx(2 / 3)
    assert key["sr_ci95"] == pytest.approx([0.2077, 0.9385], abs=1e-4)  # Wilson 95% interval of 2/3
    assert s["attempts_without_target"] == 1
    t = s["timing"]
    assert t["mean_s"]["motion"] == pytest.approx(0.5)
    assert t["mean_attempt_s"] == pytest.approx(sum(TIMINGS.values()))
    assert sum(t["share"].values()) == pytest.approx(1.0)
    assert t["trials_per_minute"] == pytest.approx(60 * 2 / 30.0)
    assert "first_attempt_sr" not in s


def test_summary_isolated_first_attempt(tmp_path):
    w = ResultsWriter(tmp_path)
    w.write_config(config("isolated"))
    # trial 0: success at once; trial 1: fails then succeeds; trial 2: fails twice
    plan = {0: ["success"], 1: ["slipped", "success"], 2: ["empty", "unreachable"]}
    for t, outs in plan.items():
        for i, o in enumerate(outs):
            w.append_attempt(attempt(t, i, o, "key", "GSS", kind="isolated"))
        row = trial_row(t, ["key"], ["key"] if "success" in outs else [], len(outs), outs.count("success"),
                        kind="isolated")
        row["pose_index"] = t % 2
        w.append_trial(row)
    s = summarize(load_run(tmp_path))
    assert s["sr"] == pytest.approx(2 / 5)
    assert s["first_attempt_sr"] == pytest.approx(1 / 3) and s["first_attempt_successes"] == 1
    assert "scr" not in s
    assert s["per_pose"]["0"]["trials"] == 2 and s["per_pose"]["1"]["sr"] == pytest.approx(0.5)


def test_summary_independent_of_row_order(tmp_path):
    a = write_synthetic_run(tmp_path / "a", kind="clutter", n_trials=12, seed=3, n_errors=1)
    b = tmp_path / "b"
    b.mkdir()
    (b / CONFIG_FILE).write_text((a / CONFIG_FILE).read_text())
    rng = random.Random(0)
    for name in (ATTEMPTS_FILE, TRIALS_FILE):
        lines = (a / name).read_text().splitlines()
        rng.shuffle(lines)
        (b / name).write_text("\n".join(lines) + "\n")
    sa, sb = summarize(load_run(a)), summarize(load_run(b))
    sa.pop("run_dir"), sb.pop("run_dir")
    assert json.dumps(sa, sort_keys=True) == json.dumps(sb, sort_keys=True)


def test_write_summary_is_strict_json(tmp_path):
    run_dir = hand_built_clutter(tmp_path / "run")
    with pytest.warns(RunFormatWarning, match="unfinished"):
        s = write_summary(run_dir)
    text = (run_dir / "summary.json").read_text()
    loaded = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert loaded == json.loads(json.dumps(s))
    assert loaded["sr"] == pytest.approx(10 / 13)


def test_synthetic_runs_share_scenes_across_detectors(tmp_path):
    a = load_run(write_synthetic_run(tmp_path / "a", n_trials=5, detector="baseline", p_success=0.5))
    b = load_run(write_synthetic_run(tmp_path / "b", n_trials=5, detector="full", p_success=0.9))
    assert [t["objects"] for t in a.trials] == [t["objects"] for t in b.trials]
    assert [t["seed"] for t in a.trials] == [t["seed"] for t in b.trials]


def test_packed_runs_load_and_resume_unpacked(tmp_path):
    """A committed run keeps attempts.jsonl gzipped (scripts/sanitize_runs.py --pack): it loads the
    same, and anything that appends to it (a resume) unpacks it first, so no row is lost."""
    import gzip
    import subprocess
    import sys
    from pathlib import Path

    from synthetic_runs import write_synthetic_run

    from sbgrasp.trials.results import ResultsWriter, load_run, prepare_resume

    d = write_synthetic_run(tmp_path / "r", kind="clutter", n_trials=4)
    before = load_run(d)
    script = Path(__file__).resolve().parents[1] / "scripts" / "sanitize_runs.py"
    subprocess.run([sys.executable, str(script), "--pack", str(d)], check=True, capture_output=True)
    assert not (d / "attempts.jsonl").exists() and (d / "attempts.jsonl.gz").is_file()
    assert not (d / "trials.jsonl").exists() and (d / "trials.jsonl.gz").is_file()
    with gzip.open(d / "attempts.jsonl.gz") as fh:
        assert fh.read().count(b"\n") == len(before.attempts)
    after = load_run(d)
    assert after.attempts == before.attempts and after.trials == before.trials
    assert prepare_resume(d) == {t["trial"] for t in before.trials}
    assert (d / "attempts.jsonl").is_file() and not (d / "attempts.jsonl.gz").exists()
    assert (d / "trials.jsonl").is_file() and not (d / "trials.jsonl.gz").exists()
    ResultsWriter(d).close()
    assert load_run(d).attempts == before.attempts


def test_loading_a_packed_run_leaves_it_packed(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from synthetic_runs import write_synthetic_run

    from sbgrasp.trials.results import load_run
    from sbgrasp.trials.summary import summarize

    d = write_synthetic_run(tmp_path / "r", kind="isolated", n_trials=3)
    script = Path(__file__).resolve().parents[1] / "scripts" / "sanitize_runs.py"
    subprocess.run([sys.executable, str(script), "--pack", str(d)], check=True, capture_output=True)
    summarize(load_run(d))
    assert not (d / "attempts.jsonl").exists() and (d / "attempts.jsonl.gz").is_file()


def test_dropping_timings_keeps_every_other_field_of_every_attempt(tmp_path):
    """``sanitize_runs.py --pack --drop-timings``: the attempt rows lose only ``timings_s``."""
    import subprocess
    import sys
    from pathlib import Path

    from synthetic_runs import write_synthetic_run

    from sbgrasp.trials.results import load_run

    d = write_synthetic_run(tmp_path / "r", kind="clutter", n_trials=3)
    before = load_run(d)
    assert all("timings_s" in a for a in before.attempts)
    script = Path(__file__).resolve().parents[1] / "scripts" / "sanitize_runs.py"
    subprocess.run([sys.executable, str(script), "--pack", "--drop-timings", str(d)], check=True, capture_output=True)
    after = load_run(d)
    assert after.trials == before.trials
    assert after.attempts == [{k: v for k, v in a.items() if k != "timings_s"} for a in before.attempts]


def test_rounding_keeps_six_significant_digits_and_every_other_value(tmp_path):
    """``sanitize_runs.py --pack --round``: floats keep 6 significant digits, everything else
    (integers, strings, booleans, None, the epoch ``started_at``) reads back as written."""
    import subprocess
    import sys
    from pathlib import Path

    from synthetic_runs import write_synthetic_run

    from sbgrasp.trials.results import load_run

    d = write_synthetic_run(tmp_path / "r", kind="clutter", n_trials=3)
    before = load_run(d)
    script = Path(__file__).resolve().parents[1] / "scripts" / "sanitize_runs.py"
    subprocess.run([sys.executable, str(script), "--pack", "--round", str(d)], check=True, capture_output=True)
    after = load_run(d)

    def same(a, b, key=""):
        if isinstance(a, float) and key != "started_at":
            assert isinstance(b, float) and b == pytest.approx(a, rel=5e-6, abs=0.0), (key, a, b)
        elif isinstance(a, dict):
            assert isinstance(b, dict) and a.keys() == b.keys(), key
            for k in a:
                same(a[k], b[k], k)
        elif isinstance(a, list):
            assert isinstance(b, list) and len(a) == len(b), key
            for x, y in zip(a, b):
                same(x, y, key)
        else:
            assert a == b and type(a) is type(b), (key, a, b)

    assert len(after.attempts) == len(before.attempts) and len(after.trials) == len(before.trials)
    for x, y in zip(before.attempts + before.trials, after.attempts + after.trials):
        same(x, y)
    floats = [v for a in after.attempts for v in (a.get("grasp") or []) if isinstance(v, float)]
    assert floats and all(float(f"{v:.6g}") == v for v in floats)
    assert any(float(f"{v:.6g}") != v for a in before.attempts for v in (a.get("grasp") or []))  # it did round

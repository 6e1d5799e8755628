"""The regression check: identical runs pass with identical figures, a degraded detector fails."""

import json

import pytest

from sbgrasp.bench.check import check, format_table
from sbgrasp.trials.stats import mcnemar_midp_one_sided, mcnemar_one_sided
from sbgrasp.bench.run import quality_figures
from sbgrasp.trials.protocol import Protocol
from sbgrasp.trials.runner import RunOptions, run_trials


def _figures(tmp_path, name, detector, objects):
    proto = Protocol(name="bench_test", kind="isolated", seed=11, objects=tuple(objects), poses_per_object=1)
    out = tmp_path / name
    run_trials(proto, detector, RunOptions(out_dir=str(out), workers=2, progress=False, report=False))
    return {"suite": "test", "quality": {"iso": {"protocol": "bench_test", "detector": detector,
                                                 **quality_figures(out)}}}


def test_mcnemar_one_sided():
    assert mcnemar_one_sided(0, 0) == 1.0
    assert mcnemar_one_sided(5, 0) == pytest.approx(1 / 32)
    assert mcnemar_one_sided(0, 5) == 1.0
    # mid-p: the observed split at half weight
    assert mcnemar_midp_one_sided(0, 0) == 1.0
    assert mcnemar_midp_one_sided(5, 0) == pytest.approx(0.5 / 32)
    assert mcnemar_midp_one_sided(0, 5) == pytest.approx(1 - 0.5 / 32)


@pytest.fixture(scope="module")
def objects():
    from sbgrasp.catalogue import load_catalogue

    cat = load_catalogue()
    return ["dice", "large_marker", "knife", "spoon", "phillips_screwdriver", "plastic_bolt",
            "lego_duplo", "flat_screwdriver"]


def test_identical_runs_pass_and_degraded_detector_fails(tmp_path, objects):
    ref = _figures(tmp_path, "ref", "oracle", objects)
    again = _figures(tmp_path, "again", "oracle", objects)
    assert again["quality"]["iso"]["per_trial"] == ref["quality"]["iso"]["per_trial"]
    v = check(again, ref)
    assert all(x.verdict == "pass" for x in v), format_table(v)
    bad = _figures(tmp_path, "bad", "tests.crashing_detectors:ShiftedOracle", objects)
    assert bad["quality"]["iso"]["sr"] < ref["quality"]["iso"]["sr"]
    v = check(bad, ref)
    assert any(x.verdict == "FAIL" and x.figure == "iso.sr" for x in v), format_table(v)


def test_speed_ratio_check():
    ref = {"speed": {"reference_s": 1.0, "probes": {"p": {"seconds": 2.0, "ratio": 2.0}}}}
    slower_machine = {"speed": {"reference_s": 2.0, "probes": {"p": {"seconds": 4.1, "ratio": 2.05}}}}
    slower_code = {"speed": {"reference_s": 1.0, "probes": {"p": {"seconds": 4.0, "ratio": 4.0}}}}
    assert check(slower_machine, ref, speed_tolerance=0.5)[0].verdict == "pass"
    assert check(slower_code, ref, speed_tolerance=0.5)[0].verdict == "FAIL"


def test_cli_check_exit_codes(tmp_path, capsys):
    from sbgrasp.cli import main

    figs = {"suite": "ci", "quality": {}, "speed": {"reference_s": 1.0, "probes": {"p": {"seconds": 1, "ratio": 1.0}}}}
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "figures.json").write_text(json.dumps(figs))
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps({**figs, "speed": {"reference_s": 1.0, "probes": {"p": {"seconds": 1, "ratio": 0.2}}}}))
    assert main(["bench", "check", str(tmp_path / "m"), "--against", str(ref)]) == 1
    assert main(["bench", "update", str(tmp_path / "m"), "--why", "test", "--reference", str(ref)]) == 0
    assert main(["bench", "check", str(tmp_path / "m"), "--against", str(ref)]) == 0
    assert json.loads(ref.read_text())["why"] == "test"


def _run_and_reference(tmp_path, run_figs: dict, ref_figs: dict):
    """A bench run folder tmp_path/m holding ``run_figs`` and a reference file holding ``ref_figs``."""
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "figures.json").write_text(json.dumps(run_figs))
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps(ref_figs))
    return ref


def test_update_merge_speed_keeps_the_slower_ratio_per_probe_and_the_reference_quality(tmp_path):
    from sbgrasp.cli import main

    ref_figs = {"suite": "ci", "created": "old", "quality": {}, "settings": {"kept": True},
                "speed": {"reference_s": 1.0, "probes": {"a": {"seconds": 1, "ratio": 1.0}, "b": {"seconds": 4, "ratio": 4.0}}}}
    run_figs = {"suite": "ci", "created": "new", "quality": {}, "settings": {"kept": False},
                "speed": {"reference_s": 0.5, "probes": {"a": {"seconds": 1, "ratio": 2.0}, "b": {"seconds": 1, "ratio": 2.0},
                                                         "c": {"seconds": 1, "ratio": 3.0}}}}
    ref = _run_and_reference(tmp_path, run_figs, ref_figs)
    assert main(["bench", "update", str(tmp_path / "m"), "--why", "two machine types", "--reference", str(ref),
                 "--merge-speed"]) == 0
    out = json.loads(ref.read_text())
    probes = out["speed"]["probes"]
    assert {k: v["ratio"] for k, v in probes.items()} == {"a": 2.0, "b": 4.0, "c": 3.0}
    assert probes["a"]["measured"] == "new" and probes["b"]["measured"] == "old"
    assert out["settings"] == {"kept": True} and out["speed"]["merged_from"] == ["old", "new"]
    assert main(["bench", "check", str(tmp_path / "m"), "--against", str(ref)]) == 0


def test_update_new_quality_takes_the_run_quality_and_still_merges_speed(tmp_path):
    from sbgrasp.cli import main

    ref_figs = {"suite": "ci", "created": "old", "quality": {"q": 1}, "settings": {"cell": "old"},
                "speed": {"reference_s": 1.0, "probes": {"a": {"seconds": 4, "ratio": 4.0}}}}
    run_figs = {"suite": "ci", "created": "new", "quality": {"q": 2}, "settings": {"cell": "new"},
                "speed": {"reference_s": 0.5, "probes": {"a": {"seconds": 1, "ratio": 2.0}}}}
    ref = _run_and_reference(tmp_path, run_figs, ref_figs)
    assert main(["bench", "update", str(tmp_path / "m"), "--why", "cell change", "--reference", str(ref),
                 "--new-quality"]) == 2
    assert main(["bench", "update", str(tmp_path / "m"), "--why", "cell change", "--reference", str(ref),
                 "--merge-speed", "--new-quality"]) == 0
    out = json.loads(ref.read_text())
    assert out["quality"] == {"q": 2} and out["settings"] == {"cell": "new"} and out["created"] == "new"
    assert out["speed"]["probes"]["a"]["ratio"] == 4.0 and out["speed"]["merged_from"] == ["old", "new"]


def _ap_fig(values, dataset_hash="h", views=1):
    """AP figures of ``len(values)`` frames, ``views`` consecutive frames per pile (scene)."""
    frames = [{"scene_id": f"s{i // views}", "frame": i % views, "AP": v, "AP_S": v / 2, "AP_M": v, "AP_L": v}
              for i, v in enumerate(values)]
    mean = sum(values) / len(values)
    return {"ap": {"a": {"dataset_hash": dataset_hash, "AP": mean, "AP_S": mean / 2, "AP_M": mean, "AP_L": mean,
                         "per_frame": frames}}}


def test_ap_check_pairs_piles():
    from sbgrasp.bench.check import check_ap

    ref = _ap_fig([20.0, 30.0, 10.0, 40.0, 25.0, 15.0])
    assert all(v.verdict == "pass" for v in check_ap(ref, ref, 0.05))
    worse = _ap_fig([10.0, 20.0, 5.0, 30.0, 15.0, 5.0])
    v = {x.figure: x for x in check_ap(ref, worse, 0.05)}
    assert v["a.AP"].verdict == "FAIL" and v["a.AP_S"].verdict == "FAIL"
    assert v["a.AP"].p_value == pytest.approx(0.5 / 64)   # 6 piles, every one worse: mid-p
    # the same frames as 3 piles of 2 views: 3 units, so the same drop is not resolved
    ref3, worse3 = (_ap_fig([20.0, 30.0, 10.0, 40.0, 25.0, 15.0], views=2),
                    _ap_fig([10.0, 20.0, 5.0, 30.0, 15.0, 5.0], views=2))
    v3 = {x.figure: x for x in check_ap(ref3, worse3, 0.05)}
    assert v3["a.AP"].p_value == pytest.approx(0.5 / 8) and v3["a.AP"].verdict == "pass"
    assert "3 piles (6 frames)" in v3["a.AP"].note
    mixed = _ap_fig([10.0, 40.0, 5.0, 45.0, 25.0, 15.0])
    assert check_ap(ref, mixed, 0.05)[0].verdict == "pass"
    other = _ap_fig([20.0, 30.0, 10.0, 40.0, 25.0, 15.0], dataset_hash="other")
    assert check_ap(ref, other, 0.05)[0].verdict == "FAIL"
    assert check_ap(ref, {"ap": {}}, 0.05)[0].verdict == "missing"


@pytest.mark.slow
def test_ap_entries_identical_runs_pass_and_shifted_grasps_fail(tmp_path):
    from sbgrasp.bench.check import check_ap
    from sbgrasp.bench.run import ap_figures
    from sbgrasp.bench.suite import APEntry, Suite

    suite = Suite(name="t", ap=(APEntry("ref", "antipodal"), APEntry("again", "antipodal"),
                                APEntry("bad", "tests.crashing_detectors:ShiftedAntipodal")), ap_dataset="ci")
    figs = ap_figures(suite, tmp_path, progress=False)
    assert figs["ref"]["frames"] == 16 and figs["ref"]["AP"] > 5.0
    assert figs["again"]["per_frame"] == figs["ref"]["per_frame"]
    ref = {"ap": {"x": figs["ref"]}}
    assert all(v.verdict == "pass" for v in check_ap(ref, {"ap": {"x": figs["again"]}}, 0.05))
    v = {x.figure: x for x in check_ap(ref, {"ap": {"x": figs["bad"]}}, 0.05)}
    assert figs["bad"]["AP"] < figs["ref"]["AP"]
    assert v["x.AP"].verdict == "FAIL", v["x.AP"]


def test_suite_protocols_are_the_shipped_ones_by_name():
    from types import SimpleNamespace

    from sbgrasp.bench.run import _protocol
    from sbgrasp.trials.protocol import ProtocolError, builtin_protocol

    entry = SimpleNamespace(protocol="clutter_20", scenes=None)
    assert _protocol(entry) == builtin_protocol("clutter_20")
    assert _protocol(SimpleNamespace(protocol="isolated", scenes=3)) == builtin_protocol("isolated").with_overrides(
        scenes=3)
    with pytest.raises(ProtocolError, match="no shipped protocol"):  # no silent fallback to a default
        _protocol(SimpleNamespace(protocol="isolated_nonexistent", scenes=None))

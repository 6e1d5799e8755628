"""The regression check: identical runs pass with identical figures, a degraded detector fails."""

import json

import pytest

from sbgrasp.bench.check import check, format_table, mcnemar_one_sided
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


@pytest.fixture(scope="module")
def objects():
    from sbgrasp.assets.catalogue import load_catalogue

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

"""A short, seeded run of ``benchmarks/fuzz_env.py``: malformed inputs only, through both envs."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

FUZZER = Path(__file__).resolve().parents[1] / "benchmarks" / "fuzz_env.py"


@pytest.fixture(scope="module")
def fuzz():
    spec = importlib.util.spec_from_file_location("fuzz_env", FUZZER)
    module = importlib.util.module_from_spec(spec)
    sys.modules["fuzz_env"] = module  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop("fuzz_env", None)


def test_generated_malformed_inputs_are_all_refused(fuzz):
    report = fuzz.run_fuzz(300, seed=7, valid_fraction=0.0, reset_fraction=0.05, timeout_s=30, primitives=True)
    assert report.actions == 302  # and a final valid step per env
    assert report.unexpected == 0 and report.hangs == 0, report.examples
    assert report.refused + report.reset_refused == 300 and report.reset_refused > 0
    assert report.executed == 2 and report.malformed_executed == 0 and report.state_changed == 0
    assert report.after_refusal_ok == 2 and report.after_refusal_failed == 0  # both envs still work
    assert len(report.by_family) >= len(fuzz.MALFORMED_FAMILIES)  # every family was drawn
    assert report.ok()


def test_generated_valid_actions_parse(fuzz):
    """The valid share of the fuzzer is valid (parsing only: executing them is the benchmark's job)."""
    from sbgrasp.envs.grasp_env import grasp_from_action

    rng = np.random.default_rng(3)
    for _ in range(200):
        family, action = fuzz.valid_action(rng, np.array([0.0, 0.0, 0.6]))
        g = grasp_from_action(action)
        assert np.linalg.det(g.rotation) == pytest.approx(1.0), family

"""Sealed test protocols: every shipped protocol says dev or test, and a test shares nothing with a dev one."""

from __future__ import annotations

import json

import pytest

from sbgrasp.catalogue import load_catalogue
from sbgrasp.paths import protocols_dir
from sbgrasp.trials.protocol import Protocol, ProtocolError, trial_list

SHIPPED = {p.stem: Protocol.load(p) for p in sorted(protocols_dir().glob("*.json"))}
DEV = {n: p for n, p in SHIPPED.items() if p.split == "dev"}
TEST = {n: p for n, p in SHIPPED.items() if p.split == "test"}


def test_every_shipped_protocol_says_dev_or_test():
    for path in sorted(protocols_dir().glob("*.json")):
        raw = json.loads(path.read_text())
        assert raw.get("split") in ("dev", "test"), f"{path.name} does not say whether it is dev or test"
    assert {"isolated_test", "clutter_test"} <= set(TEST)
    for name, p in DEV.items():
        assert p.chosen, f"dev protocol {name} does not say what was chosen on it"


def test_no_protocol_calls_itself_untouched_by_tuning():
    for name, p in SHIPPED.items():
        assert "never used for tuning" not in p.description.lower(), name


def test_test_protocol_rejects_choices():
    with pytest.raises(ProtocolError, match="test protocol has nothing chosen"):
        Protocol(name="t", kind="isolated", split="test", chosen=("a threshold",))
    with pytest.raises(ProtocolError, match="split"):
        Protocol(name="t", kind="isolated", split="holdout")
    with pytest.raises(ProtocolError, match="trial_order"):
        Protocol(name="t", kind="isolated", trial_order="random")


@pytest.mark.parametrize("test_name", sorted(TEST))
def test_test_seeds_are_fresh(test_name):
    seed = TEST[test_name].seed
    for name, p in DEV.items():
        assert p.seed != seed, f"{test_name} shares seed {seed} with dev protocol {name}"


@pytest.mark.parametrize("test_name", sorted(n for n, p in TEST.items() if p.kind == "isolated"))
def test_isolated_test_shares_no_pose_sequence_with_a_dev_protocol(test_name):
    """No dev protocol runs the same (object, pose index) as the test at the same trial index for
    more than a chance share of the trials (the tuning seed repeated a test sequence in 108 of 108)."""
    cat = load_catalogue()
    test = [(s.object_name, s.pose_index) for s in trial_list(TEST[test_name], cat)]
    assert len({o for o, _ in test}) == len(trial_list(TEST[test_name], cat)) // TEST[test_name].poses_per_object
    for name, p in DEV.items():
        if p.kind != "isolated":
            continue
        dev = [(s.object_name, s.pose_index) for s in trial_list(p, cat)]
        n = min(len(dev), len(test))
        same = sum(1 for i in range(n) if dev[i] == test[i])
        assert same <= max(3, n // 10), f"{test_name} repeats {same} of {n} trials of {name}"
        assert dev[:n] != test[:n]


def test_shuffled_order_is_a_permutation_fixed_by_the_seed():
    cat = load_catalogue()
    a = Protocol(name="a", kind="isolated", seed=5, poses_per_object=4, trial_order="shuffled")
    b = Protocol(name="b", kind="isolated", seed=5, poses_per_object=4)
    c = Protocol(name="c", kind="isolated", seed=6, poses_per_object=4, trial_order="shuffled")
    pa = [(s.object_name, s.pose_index) for s in trial_list(a, cat)]
    pb = [(s.object_name, s.pose_index) for s in trial_list(b, cat)]
    pc = [(s.object_name, s.pose_index) for s in trial_list(c, cat)]
    assert sorted(pa) == sorted(pb) and pa != pb and pa != pc
    assert pa == [(s.object_name, s.pose_index) for s in trial_list(a, cat)]
    assert [s.seed for s in trial_list(a, cat)] == [s.seed for s in trial_list(b, cat)]

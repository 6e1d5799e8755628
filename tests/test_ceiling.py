"""The cell's ceiling: scene probes (rehearsals in a mirror), the physics oracle, failure
attribution, disturbance, and the clutter rules against repeated failures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sbgrasp.detectors.base import DetectorInput
from sbgrasp.detectors.oracle import OracleDetector
from sbgrasp.detectors.physics_oracle import PhysicsOracleDetector, interleave, perturbed
from sbgrasp.trials.episode import rotation_distance_rad
from sbgrasp.trials.protocol import Protocol, ProtocolError


def _state(env) -> np.ndarray:
    """Every object's base pose and every robot joint position, as one vector."""
    pb = env.cell.world.pb
    parts = [np.concatenate(pb.getBasePositionAndOrientation(b)) for b in env.scene.body_ids]
    robot = env.cell.robot_id
    parts.append(np.array([s[0] for s in pb.getJointStates(robot, list(range(pb.getNumJoints(robot))))]))
    return np.concatenate(parts)


def _inp(env, obs, attempt=0, probe=None):
    lo, hi = env.workspace_box()
    return DetectorInput.from_observation(obs, workspace_min_m=lo, workspace_max_m=hi, trial=0, attempt=attempt,
                                          privileged=env.privileged_objects(), probe=probe)


def _run(probe_first: bool):
    from sbgrasp.envs.grasp_env import IsolatedGraspEnv

    env = IsolatedGraspEnv(objects=["large_marker"], with_segmentation=True)
    try:
        obs, _ = env.reset(seed=5, options={"object": "large_marker", "pose_index": 0})
        grasps = OracleDetector().detect(_inp(env, obs))
        tried = None
        if probe_first:
            probe = env.probe()
            tried = [probe.try_action(g).outcome for g in grasps[:2]]
            assert probe.simulated == 2 and probe.wall_s > 0
        obs, reward, terminated, truncated, info = env.step(grasps[0])
        return info["outcome"], _state(env), obs["depth"], tried
    finally:
        env.close()


def test_probe_leaves_the_real_scene_bit_identical():
    outcome_a, state_a, depth_a, _ = _run(probe_first=False)
    outcome_b, state_b, depth_b, tried = _run(probe_first=True)
    assert outcome_a == outcome_b
    assert np.array_equal(state_a, state_b)  # bit for bit, not approximately
    assert np.array_equal(depth_a, depth_b)
    assert tried[0] == outcome_a  # the mirror predicted this attempt


def test_probe_is_stale_after_the_next_probe():
    from sbgrasp.envs.grasp_env import IsolatedGraspEnv

    env = IsolatedGraspEnv(objects=["dice"])
    try:
        obs, _ = env.reset(seed=1)
        first = env.probe()
        env.probe()
        with pytest.raises(RuntimeError, match="stale"):
            first.try_action(np.r_[1.0, 0.05, 0.02, 0.02, np.eye(3).ravel(), 0.0, 0.0, 0.5, -1.0])
    finally:
        env.close()


def test_perturbed_shifts_along_closing_axis_and_twists_about_approach():
    row = np.zeros(17)
    row[4:13] = np.eye(3).ravel()
    row[13:16] = (0.1, 0.2, 0.3)
    out = perturbed(row, 0.004, np.deg2rad(10))
    assert np.allclose(out[13:16], (0.1, 0.204, 0.3))
    R = out[4:13].reshape(3, 3)
    assert np.allclose(R[:, 0], (1, 0, 0))  # the approach is kept
    assert np.isclose(np.degrees(rotation_distance_rad(np.eye(3), R)), 10.0)
    assert np.allclose(R @ R.T, np.eye(3))


def test_rotation_distance_treats_swapped_fingers_as_the_same_grasp():
    R = np.eye(3)
    assert rotation_distance_rad(R, R @ np.diag([1.0, -1.0, -1.0])) < 1e-9
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert np.isclose(rotation_distance_rad(R, Rz), np.pi / 2)


def test_interleave_alternates_by_rank():
    a = np.arange(3)[:, None] * np.ones((1, 17))
    b = (10 + np.arange(1))[:, None] * np.ones((1, 17))
    assert list(interleave(a, b)[:, 0]) == [0, 10, 1, 2]
    assert interleave(np.zeros((0, 17))).shape == (0, 17)


def test_physics_oracle_needs_a_probe():
    det = PhysicsOracleDetector()
    inp = DetectorInput(depth_m=np.zeros((4, 4), np.float32), intrinsics=np.eye(3), T_world_cam=np.eye(4))
    with pytest.raises(ValueError, match="probe"):
        det.detect(inp)


class _ScriptedProbe:
    """A scene probe whose outcomes are scripted by the candidate's x coordinate (row[13]):
    ``script[x] = (success, max_disturbance_m)``; perturbed rows keep their x within 1 cm."""

    def __init__(self, script):
        self.script, self.calls = script, []

    def try_action(self, row):
        from sbgrasp.sim.attempt import AttemptResult

        key = int(round(float(row[13])))
        self.calls.append(key)
        ok, moved = self.script[key]
        return AttemptResult(outcome="success" if ok else "slipped", success=ok, max_disturbance_m=moved)


class _FixedCandidates:
    """A stand-in for the oracle's candidate sources: always the same rows; counts its calls."""

    def __init__(self, keys):
        self.rows = np.zeros((len(keys), 17))
        self.rows[:, 4:13] = np.eye(3).reshape(9)
        self.rows[:, 13] = keys
        self.seed, self.calls = 0, 0

    def detect(self, inp):
        self.calls += 1
        return self.rows.copy()


def _scripted_oracle(keys, script, antipodal_keys=(), **kw):
    kw.setdefault("perturbations", 2)
    det = PhysicsOracleDetector(geometric=_FixedCandidates(keys), antipodal=_FixedCandidates(antipodal_keys), **kw)
    inp = DetectorInput(depth_m=np.zeros((4, 4), np.float32), intrinsics=np.eye(3), T_world_cam=np.eye(4),
                        privileged=[object()], probe=_ScriptedProbe(script))
    return det, inp


def test_physics_oracle_ranks_clean_robust_successes_first_and_stops_there():
    # 0 fails, 1 succeeds but drags a neighbour 5 cm, 2 drags one 3 cm, 3 succeeds cleanly, 4 never tried
    script = {0: (False, 0.0), 1: (True, 0.05), 2: (True, 0.03), 3: (True, 0.001), 4: (True, 0.0)}
    det, inp = _scripted_oracle([0, 1, 2, 3, 4], script)
    out = det.detect(inp)
    # clean first, then the disturbing successes (least disturbance first), then the rest by rank
    assert list(out[:, 13]) == [3, 2, 1, 0, 4]
    assert out[0, 0] > out[1, 0] == out[2, 0] > 0 and out[3, 0] == out[4, 0] == 0
    assert np.allclose(out[:3, 0], [1.0, 1 / 6, 1 / 6])  # (4 + robust) / 6 clean, 1/6 disturbing
    assert inp.probe.calls == [0, 1, 2, 3, 3, 3]  # disturbing successes are not perturbed; the clean
    assert det.last_stats["rehearsals"] == 6      # one that survived both perturbations ended the search
    assert det.last_stats["clean"] == 1 and det.last_stats["confirmed"] == 3


def test_physics_oracle_respects_its_rehearsal_budget_and_keeps_every_candidate():
    script = {k: (False, 0.0) for k in range(6)}
    det, inp = _scripted_oracle(list(range(6)), script, max_rehearsals=4)
    out = det.detect(inp)
    assert len(inp.probe.calls) == 4 and det.last_stats["confirmed"] == 0
    assert list(out[:, 13]) == list(range(6)) and np.all(out[:, 0] == 0)  # still an attempt to make


def test_physics_oracle_by_default_stops_at_the_first_clean_success_without_perturbations():
    # 0 fails, 1 drags a neighbour 5 cm, 2 succeeds cleanly, 3 would too but is never tried
    script = {0: (False, 0.0), 1: (True, 0.05), 2: (True, 0.001), 3: (True, 0.0)}
    det, inp = _scripted_oracle([0, 1, 2, 3], script, perturbations=0)
    assert PhysicsOracleDetector().perturbations == 0
    out = det.detect(inp)
    assert inp.probe.calls == [0, 1, 2]
    assert list(out[:, 13]) == [2, 1, 0, 3]
    assert list(out[:, 0]) == [1.0, 1.0 / 6.0, 0.0, 0.0]  # clean 1, disturbing 1/6, the rest 0
    assert det.last_stats["rehearsals"] == 3 and det.last_stats["clean"] == 1 and det.last_stats["confirmed"] == 2


def test_physics_oracle_computes_the_antipodal_candidates_only_past_the_first():
    script = {0: (True, 0.0), 1: (False, 0.0), 10: (True, 0.0), 11: (True, 0.0)}
    det, inp = _scripted_oracle([0, 1], script, antipodal_keys=[10, 11], perturbations=0)
    out = det.detect(inp)  # the first geometric candidate decides: no antipodal call, geometric rows only
    assert det.antipodal.calls == 0 and inp.probe.calls == [0] and not det.last_stats["antipodal"]
    assert list(out[:, 13]) == [0, 1] and det.last_stats["candidates"] == 2
    script[0] = (False, 0.0)
    det, inp = _scripted_oracle([0, 1], script, antipodal_keys=[10, 11], perturbations=0)
    out = det.detect(inp)  # past the first: the interleaved order, as before
    assert det.antipodal.calls == 1 and inp.probe.calls == [0, 10] and det.last_stats["antipodal"]
    assert list(out[:, 13]) == [10, 0, 1, 11]
    det, inp = _scripted_oracle([], script, antipodal_keys=[10, 11], perturbations=0)
    assert list(det.detect(inp)[:, 13]) == [10, 11] and inp.probe.calls == [10]  # no geometric candidate


def test_physics_oracle_choice_does_not_depend_on_when_the_antipodal_candidates_are_computed():
    rng = np.random.default_rng(7)
    for _ in range(200):
        geo = list(range(int(rng.integers(0, 6))))
        anti = list(range(100, 100 + int(rng.integers(0, 6))))
        script = {k: (bool(rng.random() < 0.4), float(rng.choice([0.0, 0.05]))) for k in geo + anti}
        budget = int(rng.integers(1, 13))
        for p in (0, 2):
            runs = []
            for lazy in (True, False):
                det, inp = _scripted_oracle(geo, script, antipodal_keys=anti, perturbations=p,
                                            antipodal_when_needed=lazy, max_rehearsals=budget)
                out = det.detect(inp)
                runs.append((inp.probe.calls, out[:1].tolist(), det.last_stats["confirmed"]))
            assert runs[0] == runs[1]  # the same rehearsals, the same first grasp and score


def test_attribution_oracle_stops_at_the_first_success_clean_or_not():
    from sbgrasp.detectors.physics_oracle import attribution_oracle

    script = {0: (False, 0.0), 1: (True, 0.05), 2: (True, 0.0)}
    att = attribution_oracle()
    assert att.stop_at_first_success and att.perturbations == 0 and att.max_rehearsals == 10
    det, inp = _scripted_oracle([0, 1, 2], script, perturbations=0, stop_at_first_success=True)
    out = det.detect(inp)
    assert inp.probe.calls == [0, 1] and det.last_stats["confirmed"] == 1 and out[0, 13] == 1
    # the search it replaces (stop at a clean success only) finds a success exactly when this one does
    for successes in ({}, {1}, {2}, {0, 2}):
        script = {k: (k in successes, 0.05 if k == 1 else 0.0) for k in range(3)}
        found = []
        for first in (True, False):
            det, inp = _scripted_oracle([0, 1, 2], script, perturbations=0, stop_at_first_success=first)
            det.detect(inp)
            found.append(det.last_stats["confirmed"] > 0)
        assert found[0] == found[1] == bool(successes)


def test_protocol_rules_are_validated_and_recorded():
    p = Protocol(name="x", kind="clutter", skip_repeated_failures=True, max_consecutive_failures=2)
    d = p.to_dict()
    assert d["skip_repeated_failures"] is True and d["max_consecutive_failures"] == 2
    assert d["repeat_distance_m"] == 0.01 and d["repeat_angle_deg"] == 15.0
    assert Protocol.from_dict({k: v for k, v in d.items() if k not in ("repeat_distance_m",)}).repeat_distance_m == 0.01
    with pytest.raises(ProtocolError):
        Protocol(name="x", kind="clutter", max_consecutive_failures=0)
    with pytest.raises(ProtocolError):
        Protocol(name="x", kind="clutter", repeat_angle_deg=0.0)


class _SameGraspDetector:
    """Always proposes one fixed world-frame grasp far above the table (it closes on nothing)."""

    name = "same-grasp"
    privileged = False

    def detect(self, inp):
        R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # approach straight down
        row = np.zeros(17)
        row[0], row[1], row[2], row[3] = 1.0, 0.05, 0.02, 0.02
        row[4:13] = R.ravel()
        row[13:16] = (0.5, 0.0, 0.25)
        row[16] = -1
        rows = [row]
        twisted = row.copy()
        twisted[13] += 0.03  # a second, distinct candidate 3 cm away
        twisted[0] = 0.5
        rows.append(twisted)
        from sbgrasp.grasp import transform_grasp_array

        return transform_grasp_array(np.stack(rows), np.linalg.inv(inp.T_world_cam))


def _clutter_protocol(**kw):
    return Protocol(name="rules", kind="clutter", seed=3, scenes=1, num_objects=(2, 2), max_attempts=4,
                    objects=("dice", "sponge"), select="top", **kw)


def _run_rules(tmp_path, name, **kw):
    from sbgrasp.trials.episode import make_env, run_trial
    from sbgrasp.trials.protocol import trial_list

    proto = _clutter_protocol(**kw)
    env = make_env(proto)
    try:
        spec = trial_list(proto, env.unwrapped.builder.catalogue)[0]
        rows, trial = run_trial(env, _SameGraspDetector(), proto, spec)
    finally:
        env.close()
    return rows, trial


def test_repeated_failures_are_skipped_and_consecutive_failures_end_a_scene(tmp_path):
    rows, trial = _run_rules(tmp_path, "plain")
    assert [r["outcome"] for r in rows] == ["empty"] * 4  # the same grasp, four times
    assert trial["end_reason"] == "max_attempts"
    assert all(r["max_disturbance_m"] < 0.01 and r["objects_moved"] == 0 for r in rows)

    rows, trial = _run_rules(tmp_path, "skip", skip_repeated_failures=True)
    assert [r["outcome"] for r in rows] == ["empty", "empty", "no_grasp"]
    assert rows[1]["skipped_repeats"] == 1 and rows[2]["skipped_repeats"] == 2
    assert rows[2]["detail"] == "every candidate repeats a failed grasp"
    assert trial["end_reason"] == "no_grasp"
    grasps = [np.array(r["grasp"]) for r in rows[:2]]
    assert np.linalg.norm(grasps[0][13:16] - grasps[1][13:16]) > 0.02  # the second try was the other grasp

    rows, trial = _run_rules(tmp_path, "stop", max_consecutive_failures=2)
    assert len(rows) == 2 and trial["end_reason"] == "consecutive_failures"


@pytest.mark.slow
def test_physics_oracle_run_records_rehearsals_and_attribution(tmp_path):
    from sbgrasp.trials.runner import RunOptions, run_trials

    proto = Protocol(name="iso", kind="isolated", seed=11, objects=("dice", "large_marker"), poses_per_object=1)
    s = run_trials(proto, "physics-oracle", RunOptions(out_dir=str(tmp_path / "po"), progress=False))
    assert s["successes"] == 2
    rows = [json.loads(l) for l in (tmp_path / "po" / "attempts.jsonl").read_text().splitlines()]
    for r in rows:
        st = r["detector_stats"]
        assert st["rehearsals"] >= 1 and st["confirmed"] >= 1 and st["wall_s"] > 0
    # attribution: an antipodal failure is split into "detector" / "cell"
    s = run_trials(proto, "antipodal", RunOptions(out_dir=str(tmp_path / "ap"), progress=False,
                                                  attribute_failures=True))
    rows = [json.loads(l) for l in (tmp_path / "ap" / "attempts.jsonl").read_text().splitlines()]
    for r in rows:
        assert ("attribution" in r) == (not r["success"])
        if not r["success"]:
            assert r["attribution"] in ("detector", "cell") and r["attribution_rehearsals"] >= 1
    # a detector that offers nothing fails by no_grasp: attributed too (the oracle grasps the dice)
    run_trials(proto.with_overrides(objects=("dice",)), "tests.crashing_detectors:empty_detector",
               RunOptions(out_dir=str(tmp_path / "none"), progress=False, attribute_failures=True))
    rows = [json.loads(l) for l in (tmp_path / "none" / "attempts.jsonl").read_text().splitlines()]
    assert [r["outcome"] for r in rows] == ["no_grasp"] and rows[0]["attribution"] == "detector"


def test_summary_counts_attribution_disturbance_and_end_reasons(tmp_path):
    from sbgrasp.trials.report import write_report
    from synthetic_runs import write_synthetic_run
    from sbgrasp.trials.summary import summarize

    run = write_synthetic_run(tmp_path / "run", kind="clutter", n_trials=4, seed=1)
    path = run / "attempts.jsonl"
    rows = [json.loads(l) for l in path.read_text().splitlines()]
    failures = [r for r in rows if not r["success"]]
    assert failures
    for i, r in enumerate(rows):
        r["grasp"] = r.get("grasp") or [0.0] * 17
        r["max_disturbance_m"] = 0.02 if i == 0 else 0.001
        r["objects_moved"] = 1 if i == 0 else 0
        if not r["success"]:
            r["attribution"] = "cell" if r is failures[0] else "detector"
            r["attribution_rehearsals"] = 3
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    trials_path = run / "trials.jsonl"
    trials = [json.loads(l) for l in trials_path.read_text().splitlines()]
    for t in trials:
        t["end_reason"] = "cleared" if t["trial"] % 2 else "max_attempts"
    trials_path.write_text("".join(json.dumps(t) + "\n" for t in trials))
    s = summarize(run)
    fa = s["failure_attribution"]
    assert fa["failures_attributed"] == len(failures) and fa["cell"] == 1 and fa["detector"] == len(failures) - 1
    assert sum(d["cell"] + d["detector"] for d in fa["per_outcome"].values()) == len(failures)
    assert fa["rehearsals"] == 3 * len(failures)
    d = s["disturbance"]
    assert d["attempts_measured"] == len(rows) and d["attempts_moving_others"] == 1 and d["objects_moved"] == 1
    assert s["end_reasons"] == {"cleared": 2, "max_attempts": 2}
    md, _ = write_report(run)
    text = md.read_text()
    assert "Failure attribution" in text and "Disturbance" in text


def test_hand_sweep_hits_sees_the_approach_path_not_the_slab():
    from sbgrasp.detectors.oracle import hand_sweep_hits

    row = np.zeros(17)
    R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # approach straight down (-z)
    row[1], row[3] = 0.04, 0.02
    row[4:13] = R.ravel()
    row[13:16] = (0.5, 0.0, 0.05)
    slab = np.array([[0.5, 0.0, 0.05], [0.5, 0.015, 0.04]])          # between the pads
    assert hand_sweep_hits(slab, row, sweep_m=0.10) == 0
    beside_pad = np.array([[0.5, 0.025, 0.04]])                       # where the right pad ends up
    assert hand_sweep_hits(beside_pad, row, sweep_m=0.10) == 1
    above_palm = np.array([[0.5, 0.0, 0.05 + 0.15]])                  # on the path of the palm / housing
    assert hand_sweep_hits(above_palm, row, sweep_m=0.10) == 1
    assert hand_sweep_hits(above_palm, row, sweep_m=0.0) == 1          # the wrist is there even at the grasp
    far = np.array([[0.7, 0.2, 0.05]])
    assert hand_sweep_hits(far, row, sweep_m=0.10) == 0
    # a neighbour's points between the pads: the jaws would close on it with the target
    mixed = np.array([[0.5, -0.01, 0.04], [0.5, 0.015, 0.04]])
    assert hand_sweep_hits(mixed, row, sweep_m=0.10, others=np.array([False, False])) == 0
    assert hand_sweep_hits(mixed, row, sweep_m=0.10, others=np.array([False, True])) == 1
    up_the_pads = np.array([[0.5, 0.015, 0.05 + 0.03]])  # between the 6 cm pads, 3 cm above the grasp point
    assert hand_sweep_hits(up_the_pads, row, sweep_m=0.0) == 0
    assert hand_sweep_hits(up_the_pads, row, sweep_m=0.0, others=np.array([True])) == 1
    below_tips = np.array([[0.5, 0.015, 0.05 - 0.03]])   # under the fingertips (depth 2 cm): not closed on
    assert hand_sweep_hits(below_tips, row, sweep_m=0.0, others=np.array([True])) == 0


def test_oracle_grasps_a_flat_key_and_retries_where_its_first_pass_finds_nothing():
    from dataclasses import replace

    from sbgrasp.envs.grasp_env import IsolatedGraspEnv
    from sbgrasp.grasp import transform_grasp_array

    env = IsolatedGraspEnv(objects=["key"], with_segmentation=True)
    try:
        obs, _ = env.reset(seed=3, options={"object": "key", "pose_index": 0})
        inp = _inp(env, obs)
        top = max(o.T_world_obj[2, 3] for o in inp.privileged)
        assert top < 0.01  # lying flat: 3 mm thick
        grasps = OracleDetector().detect(inp)
        assert len(grasps) > 0
        world = transform_grasp_array(grasps, inp.T_world_cam)
        tips_z = world[:, 15] + world[:, 3] * world[:, 10]  # t_z + depth x (approach)_z, R[2, 0] = row[10]
        assert np.all(tips_z >= inp.workspace_min_m[2] + 0.001)  # fingertips above the table
        deep = replace(OracleDetector().sampler, min_depth_m=0.004)  # the old bar: 4 mm of pad past the point
        assert len(OracleDetector(sampler=deep, retry_sampler=replace(deep, num_seeds=400)).detect(inp)) == 0
        hopeless = replace(OracleDetector().sampler, min_quality=1.01)  # no contact is that antipodal
        assert len(OracleDetector(sampler=hopeless, retry_sampler=None).detect(inp)) == 0
        assert len(OracleDetector(sampler=hopeless).detect(inp)) > 0  # the second pass finds them
    finally:
        env.close()

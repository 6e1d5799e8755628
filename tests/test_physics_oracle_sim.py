"""The physics oracle's search in a real mirror (issue 32): the default oracle (no perturbations,
antipodal candidates only past the first) against the earlier one (``perturbations=2,
antipodal_when_needed=False``) on one isolated scene, and failure attribution's early stop.
Every test here builds a PyBullet world."""

from __future__ import annotations

import numpy as np

from sbgrasp.detectors.base import DetectorInput
from sbgrasp.detectors.physics_oracle import PhysicsOracleDetector, attribution_oracle


def _inp(env, obs, probe):
    lo, hi = env.workspace_box()
    return DetectorInput.from_observation(obs, workspace_min_m=lo, workspace_max_m=hi, trial=0, attempt=0,
                                          privileged=env.privileged_objects(), probe=probe)


def test_default_oracle_chooses_the_earlier_oracles_grasp_in_a_third_of_the_rehearsals():
    from sbgrasp.envs.grasp_env import IsolatedGraspEnv

    env = IsolatedGraspEnv(objects=["large_marker"], with_segmentation=True)
    try:
        obs, _ = env.reset(seed=5, options={"object": "large_marker", "pose_index": 0})
        before = PhysicsOracleDetector(perturbations=2, antipodal_when_needed=False)
        out_before = before.detect(_inp(env, obs, env.probe()))
        after = PhysicsOracleDetector()
        out_after = after.detect(_inp(env, obs, env.probe()))  # a fresh mirror of the same state
        # the first candidate succeeds cleanly and survives both perturbations: the earlier oracle
        # spent 3 rehearsals on it, the default spends 1 and skips the antipodal candidates
        assert before.last_stats["rehearsals"] == 3 and before.last_stats["robust"] == 2
        assert after.last_stats["rehearsals"] == 1 and after.last_stats["clean"] == 1
        assert before.last_stats["antipodal"] and not after.last_stats["antipodal"]
        assert np.array_equal(out_after[0], out_before[0])  # the same grasp, the same score (1.0)
        assert out_after[0, 0] == 1.0
        assert len(out_after) <= len(out_before)
        _, _, _, _, info = env.step(out_after[0])
        assert info["outcome"] == "success"  # and it succeeds in the real scene, as rehearsed
    finally:
        env.close()


def test_attribution_stops_at_the_first_success_in_the_mirror():
    from sbgrasp.envs.grasp_env import IsolatedGraspEnv

    env = IsolatedGraspEnv(objects=["dice"], with_segmentation=True)
    try:
        obs, _ = env.reset(seed=1)
        att = attribution_oracle()
        att.detect(_inp(env, obs, env.probe()))
        outcomes = att.last_stats["rehearsal_outcomes"]
        assert att.last_stats["confirmed"] == 1 and outcomes[-1] == "success"
        assert "success" not in outcomes[:-1] and att.last_stats["rehearsals"] == len(outcomes)
    finally:
        env.close()

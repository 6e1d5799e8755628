"""A test fixture: fake but schema-valid run directories, written without the simulator.

Used by the results / summary / comparison / report tests (``from synthetic_runs import
write_synthetic_run``: pytest puts ``tests/`` on ``sys.path``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

from sbgrasp.trials.results import KINDS, ResultsWriter


def write_synthetic_run(
    run_dir: str | os.PathLike,
    *,
    kind: str = "clutter",
    n_trials: int = 20,
    seed: int = 0,
    p_success: float | dict = 0.7,
    detector: str = "synthetic",
    protocol_name: str | None = None,
    max_attempts: int | None = None,
    objects: Iterable[tuple[str, str]] | None = None,
    n_errors: int = 0,
    env: dict | None = None,
) -> Path:
    """Write a fake but schema-valid run (results, summaries and reports tested without a simulator).

    Trial ``i`` gets seed ``seed * 1000 + i`` and its objects from an rng seeded by that
    trial seed only, so two synthetic runs with the same ``seed`` share their scenes
    (like real runs with different detectors). ``p_success`` is a rate or a dict
    ``{scale_class: rate}``; attempt outcomes come from an rng that also depends on
    ``detector``. The last ``n_errors`` trials get status "error".
    """
    import zlib

    import numpy as np

    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    objects = list(objects or [
        ("fork", "GSS"), ("spoon", "GSS"), ("key", "GSS"), ("dice", "GSS"), ("large_marker", "GSS"),
        ("mustard_bottle", "GDS"), ("banana", "GDS"), ("mug", "GDS"), ("cracker_box", "large"),
    ])
    if max_attempts is None:
        max_attempts = 1 if kind == "isolated" else 8
    env = env if env is not None else {
        "cell": {"physics": {"dt_s": 1.0 / 240.0, "solver_iterations": 100},
                 "gripper": {"grip_force_n": 40.0},
                 "camera": {"noise": "d435", "renderer": "tiny"}},
    }
    writer = ResultsWriter(run_dir, fsync=False)
    writer.write_config({
        "protocol": {"name": protocol_name or f"synthetic_{kind}", "kind": kind, "seed": seed,
                     "trials": n_trials, "max_attempts": max_attempts},
        "detector": {"name": detector},
        "env": env,
        "sbgrasp_version": "synthetic",
        "started": "2024-01-01T00:00:00+00:00",
    })
    det_salt = zlib.crc32(detector.encode())
    fail_outcomes = ("empty", "slipped", "unreachable", "collision", "wrong_object", "no_grasp")
    for i in range(n_trials):
        tseed = seed * 1000 + i
        scene_rng = np.random.default_rng(tseed)
        act_rng = np.random.default_rng([tseed, det_salt])
        if kind == "isolated":
            placed = [objects[int(scene_rng.integers(len(objects)))]]
        else:
            k = int(scene_rng.integers(5, 7))
            picks = scene_rng.choice(len(objects), size=min(k, len(objects)), replace=False)
            placed = [objects[int(j)] for j in sorted(picks)]
        status = "error" if i >= n_trials - n_errors else "done"
        remaining = list(placed)
        removed: list[str] = []
        n_att = n_succ = 0
        for a in range(max_attempts if status == "done" else 1):
            if not remaining:
                break
            name, cls = remaining[int(act_rng.integers(len(remaining)))]
            p = p_success.get(cls, 0.5) if isinstance(p_success, dict) else p_success
            ok = bool(act_rng.random() < p)
            outcome = "success" if ok else str(fail_outcomes[int(act_rng.integers(len(fail_outcomes)))])
            if ok:
                remaining.remove((name, cls))
                removed.append(name)
            t = {"detect": float(act_rng.uniform(0.05, 0.2)), "render": float(act_rng.uniform(0.05, 0.1)),
                 "ik": 0.01, "motion": float(act_rng.uniform(0.5, 1.0)), "grip": 0.2, "lift": 0.3,
                 "physics": float(act_rng.uniform(0.1, 0.3))}
            no_target = outcome == "no_grasp"
            writer.append_attempt({
                "trial": i, "seed": tseed, "kind": kind, "attempt": a,
                "target_object": None if no_target else name, "scale_class": None if no_target else cls,
                "outcome": outcome, "success": ok, "lifted_object": name if ok else None,
                "grasp": None if no_target else [float(x) for x in act_rng.normal(size=17)],
                "grasp_width_m": None if no_target else float(act_rng.uniform(0.01, 0.08)),
                "timings_s": t, "sim_time_s": float(act_rng.uniform(3, 6)),
            })
            n_att += 1
            n_succ += ok
            if kind == "isolated" and ok:
                break
        writer.append_trial({
            "trial": i, "seed": tseed, "kind": kind, "status": status,
            "error": "RuntimeError: synthetic failure" if status == "error" else None, "retries": 0,
            "objects": [n for n, _ in placed], "objects_placed": len(placed),
            "removed": removed, "objects_removed": len(removed), "attempts": n_att, "successes": n_succ,
            "wall_s": float(scene_rng.uniform(5, 15)), "pose_index": (i % 3) if kind == "isolated" else None,
        })
    return Path(run_dir)

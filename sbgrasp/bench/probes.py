"""Speed probes. Each returns wall seconds of a fixed workload; the check compares each probe's
ratio to :func:`reference_workload`, timed in the same run, so a slower machine does not fail it.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np


def _best_of(fn: Callable[[], None], repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return float(best)


def reference_workload() -> float:
    """A fixed single-threaded workload independent of sbgrasp's code (like the probes, which are
    single-threaded C++ physics and Python): numpy sorting and a plain Python loop. No BLAS, whose
    thread pool would react to machine load differently from the probes."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=400_000)

    def work():
        for _ in range(3):
            np.sort(a)
        s = 0.0
        for i in range(300_000):
            s += (i % 7) * 0.5
        return s

    return _best_of(work)


class _Fixture:
    """A cell with primitive objects, shared by the simulator probes."""

    def __init__(self):
        import gymnasium as gym

        import sbgrasp  # noqa: F401
        from sbgrasp.assets.primitives import primitive_catalogue

        self.tmp = tempfile.mkdtemp()
        cat = primitive_catalogue(Path(self.tmp))
        self.env = gym.make("sbgrasp/ClutterGrasp-v0", catalogue=cat, num_objects=6,
                            objects=["cube17", "marker20", "bar", "can", "box", "block", "rod8"])
        self.iso = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=cat, objects=["cube17"], action_frame="world")
        self.obs, _ = self.env.reset(seed=1)

    def close(self):
        self.env.close()
        self.iso.close()


def probe_physics(fx: _Fixture) -> float:
    world = fx.env.unwrapped.cell.world
    return _best_of(lambda: world.step(500))


def probe_ik(fx: _Fixture) -> float:
    from sbgrasp.sim.ik import solve_ik

    x = np.array([0, 0, -1.0])
    y = np.array([0, 1.0, 0])
    R = np.stack([x, y, np.cross(x, y)], 1)
    poses = []
    for px in np.linspace(0.3, 0.7, 5):
        for py in np.linspace(-0.2, 0.2, 4):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, (px, py, 0.05)
            poses.append(T)
    return _best_of(lambda: [solve_ik(T) for T in poses])


def probe_render(fx: _Fixture) -> float:
    cam = fx.env.unwrapped.cell.camera
    rng = np.random.default_rng(0)
    return _best_of(lambda: [cam.render(rng) for _ in range(3)])


def _attempt_once(env) -> None:
    env.reset(seed=3, options={"object": "cube17", "pose_index": 0})
    genv = env.unwrapped
    body = genv.scene.objects[0].body_id
    lo, hi = genv.cell.world.pb.getAABB(body)
    c = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2]]
    env.step(np.array([*c, 0, 0, -1, 1, 0, 0, 0.037, 0.012]))


def probe_isolated_trial(fx: _Fixture) -> float:
    return _best_of(lambda: _attempt_once(fx.iso), repeats=2)


def probe_detect(fx: _Fixture, detector: str) -> float:
    from sbgrasp.detectors.base import DetectorInput
    from sbgrasp.detectors.registry import load_detector

    genv = fx.env.unwrapped
    lo, hi = genv.workspace_box()
    det = load_detector(detector)
    inp = DetectorInput.from_observation(fx.obs, workspace_min_m=lo, workspace_max_m=hi,
                                         privileged=genv.privileged_objects() if det.privileged else [],
                                         trial=0, attempt=0)
    det.detect(inp)  # warm-up (imports, caches)
    return _best_of(lambda: det.detect(inp))


PROBES: dict[str, Callable] = {
    "physics_500_steps": probe_physics,
    "ik_20_poses": probe_ik,
    "render_3_frames": probe_render,
    "isolated_trial": probe_isolated_trial,
}


def run_probes(names: list[str], detectors: list[str]) -> dict:
    """Seconds per probe and the reference workload, measured in this process now."""
    ref_before = reference_workload()
    fx = _Fixture()
    out = {}
    try:
        for n in names:
            out[n] = PROBES[n](fx)
        for d in detectors:
            out[f"detect_{d}"] = probe_detect(fx, d)
    finally:
        fx.close()
    ref_after = reference_workload()
    return {"reference_s": min(ref_before, ref_after), "probes_s": out}

"""How the physics settings hold small objects: success of known-good grasps, per time step and
grip force, on the primitive objects (17 mm cube 5 g, 8 mm rod, 20 mm marker, thin handle, can).

Run: python benchmarks/bench_grip.py [--seeds 10]
Prints successes / seeds and wall time per attempt for each (dt, solver iterations, grip force).
This is the measurement behind the cell's default physics (see README, "Physics settings").
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import sbgrasp  # noqa: E402,F401
from sbgrasp.assets.primitives import primitive_catalogue  # noqa: E402
from sbgrasp.sim.cell import CellConfig  # noqa: E402
from sbgrasp.sim.gripper import GripperConfig  # noqa: E402
from sbgrasp.sim.world import PhysicsConfig  # noqa: E402
from tests.test_grasp_physics import known_good_action  # noqa: E402

OBJECTS = [("cube17", 0), ("rod8", 2), ("marker20", 2), ("thin_handle", 0), ("can", 0)]
SETTINGS = [(1 / 240, 150, 80.0), (1 / 240, 100, 80.0), (1 / 240, 150, 120.0), (1 / 240, 100, (40.0, 120.0)), (1 / 240, 100, 120.0), (1 / 240, 100, 40.0), (1 / 240, 50, 40.0), (1 / 240, 30, 40.0), (1 / 240, 50, 20.0), (1 / 240, 50, 10.0), (1 / 480, 50, 40.0), (1 / 1000, 50, 40.0)]


def _gripper(force) -> GripperConfig:
    """A number: that force throughout; (contact, hold): close at ``contact`` N, then hold at ``hold`` N."""
    if isinstance(force, tuple):
        return GripperConfig(contact_force_n=force[0], grip_force_n=force[1])
    return GripperConfig(grip_force_n=force)


def _label(force) -> str:
    return f"{force[0]:.0f}>{force[1]:.0f}" if isinstance(force, tuple) else f"{force:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    cat = primitive_catalogue(Path(tempfile.mkdtemp()))
    print(f"{'dt_s':>9} {'iters':>5} {'force_N':>7}  " + "  ".join(f"{n:>12}" for n, _ in OBJECTS) + "  s/attempt")
    for dt, iters, force in SETTINGS:
        cfg = dataclasses.replace(CellConfig(), physics=PhysicsConfig(dt_s=dt, solver_iterations=iters),
                                  gripper=_gripper(force))
        env = gym.make("sbgrasp/IsolatedGrasp-v0", catalogue=cat, action_frame="world", cell_config=cfg,
                       objects=[n for n, _ in OBJECTS])
        cells, t_total, n_total = [], 0.0, 0
        for name, pose in OBJECTS:
            ok = 0
            for s in range(args.seeds):
                env.reset(seed=1000 + s, options={"object": name, "pose_index": pose})
                t0 = time.perf_counter()
                *_, info = env.step(known_good_action(env))
                t_total += time.perf_counter() - t0
                n_total += 1
                ok += info["outcome"] == "success"
            cells.append(f"{ok:>5}/{args.seeds:<6}")
        env.close()
        print(f"{dt:9.5f} {iters:5d} {_label(force):>7}  " + "  ".join(f"{c:>12}" for c in cells) + f"  {t_total / n_total:.2f}")


if __name__ == "__main__":
    main()

"""How much of a clutter step the constraint solver costs: the lever "fewer solver iterations in
phases without contact" (issue 32), measured before anything is changed.

In settled scenes of the shipped clutter protocol (one process, one core) the arm moves through
free space (a slow joint sweep, nothing touching it, as on the way to a pre-grasp) while the wall
time of each ``stepSimulation`` is taken at the shipped solver iterations and at fewer (the same
scene state before each setting), once with the objects awake (as just after the scene settled,
and as a pile is for PyBullet's first 2 s at rest) and once with them put to sleep (as PyBullet
does after 2 s at rest, ``physics.sleep_threshold``). ``performCollisionDetection`` alone (broad
and narrow phase, no solver) is timed on the same states: no iteration count makes a step
cheaper than that.

Run: python benchmarks/bench_solver.py [--scenes 3] [--steps 240] [--iterations 150 50 20 5] [--json OUT]
Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path


def _time_steps(world, arm, q0, steps: int) -> float:
    """Mean wall seconds of one step while the arm sweeps its first joint by 0.2 rad (free space)."""
    import numpy as np

    t_total = 0.0
    for k in range(steps):
        q = np.array(q0, dtype=float)
        q[0] += 0.2 * (k + 1) / steps
        arm.hold(q)
        t = time.perf_counter()
        world.pb.stepSimulation()
        t_total += time.perf_counter() - t
    return t_total / steps


def _time_collision(world, steps: int) -> float:
    t = time.perf_counter()
    for _ in range(steps):
        world.pb.performCollisionDetection()
    return (time.perf_counter() - t) / steps


def measure(scenes: int, steps: int, iterations: list[int]) -> dict:
    from sbgrasp.trials.episode import make_env
    from sbgrasp.trials.protocol import resolve_protocol

    proto = resolve_protocol("clutter")
    env = make_env(proto)
    cell = env.unwrapped.grasp_cell.cell
    world, arm = cell.world, cell.arm
    pb = world.pb
    shipped = int(world.physics.solver_iterations)
    # every timing starts from the same saved state with the objects' activation set explicitly:
    # restoreState does not restore PyBullet's rest timers, so timings run one after another
    # would otherwise let the pile fall asleep part-way
    activation = {"awake": pb.ACTIVATION_STATE_WAKE_UP, "put to sleep": pb.ACTIVATION_STATE_SLEEP}
    rows = []
    try:
        for i in range(scenes):
            env.reset(seed=proto.seed + i)
            q0 = arm.joint_positions()
            bodies = [o.body_id for o in env.unwrapped.grasp_cell.privileged_objects()]
            saved = pb.saveState()
            for state, flag in activation.items():
                row = {"scene": i, "state": state, "objects": len(bodies), "step_s": {}}

                def start():
                    pb.restoreState(saved)
                    for b in bodies:
                        pb.changeDynamics(b, -1, activationState=flag)

                for n in iterations:
                    start()
                    pb.setPhysicsEngineParameter(numSolverIterations=n)
                    row["step_s"][n] = _time_steps(world, arm, q0, steps)
                pb.setPhysicsEngineParameter(numSolverIterations=shipped)
                start()
                row["collision_s"] = _time_collision(world, steps)
                rows.append(row)
            pb.removeState(saved)
    finally:
        env.close()
    out = {"shipped_iterations": shipped, "steps": steps, "rows": rows, "summary": {}}
    for state in activation:
        sel = [r for r in rows if r["state"] == state]
        s = {f"step_s_{n}": statistics.median(r["step_s"][n] for r in sel) for n in iterations}
        s["collision_s"] = statistics.median(r["collision_s"] for r in sel)
        out["summary"][state] = s
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--steps", type=int, default=240)
    ap.add_argument("--iterations", type=int, nargs="+", default=[150, 50, 20, 5])
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    res = measure(args.scenes, args.steps, args.iterations)
    base = res["shipped_iterations"]
    for state, s in res["summary"].items():
        ref = s.get(f"step_s_{base}") or s[f"step_s_{args.iterations[0]}"]
        parts = ", ".join(f"{n} it {s[f'step_s_{n}'] * 1e3:.2f} ms ({s[f'step_s_{n}'] / ref:.2f}x)" for n in args.iterations)
        print(f"objects {state}: one step with the arm in free space: {parts}; "
              f"collision detection alone {s['collision_s'] * 1e3:.2f} ms ({s['collision_s'] / ref:.2f}x)")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()

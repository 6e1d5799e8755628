#!/usr/bin/env python3
"""What the thin-part mask (``sbgrasp.detectors.learned.thin_part_mask``) marks under each depth-noise model.

    python scripts/thin_parts_noise.py [--noise none d435 kinect dexnet]

Renders single objects lying in their first resting pose (``sbgrasp/IsolatedGrasp-v0``; two
flat keys, a dice, a spoon, a nut, fixed seeds) and prints, per noise model and frame, the
points marked thin within 3 cm of the object's centre (``near``: the part found) and more than
8 cm from it (``far``: the table, or a long part's far end such as the spoon's handle).
"""

from __future__ import annotations

import argparse

import numpy as np

FRAMES = [(3, "key"), (11, "key"), (5, "dice"), (6, "spoon"), (7, "plastic_nut")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--noise", nargs="+", default=["none", "d435", "kinect", "dexnet"])
    a = ap.parse_args(argv)
    import gymnasium

    import sbgrasp  # noqa: F401  (registers the envs)
    from sbgrasp.detectors import learned as L
    from sbgrasp.detectors.base import DetectorInput

    print("noise   | " + " | ".join(f"{o} (seed {s}) near / far" for s, o in FRAMES))
    for noise in a.noise:
        env = gymnasium.make("sbgrasp/IsolatedGrasp-v0", noise=noise)
        cells = []
        try:
            for seed, obj in FRAMES:
                obs, _ = env.reset(seed=seed, options={"object": obj, "pose_index": 0})
                lo, hi = env.unwrapped.workspace_box()
                inp = DetectorInput.from_observation(obs, workspace_min_m=lo, workspace_max_m=hi)
                centre = np.asarray(env.unwrapped.grasp_cell.privileged_objects()[0].T_world_obj)[:3, 3]
                world, _, _, thin = L._workspace_masks(inp, inp.point_cloud("camera"), L.FG_HEIGHT_M,
                                                       L.MARGIN_M, thin_parts=True)
                r = np.linalg.norm(world[:, :2] - centre[:2], axis=1)
                cells.append(f"{int((thin & (r < 0.03)).sum())} / {int((thin & (r > 0.08)).sum())}")
        finally:
            env.close()
        print(f"{noise:7s} | " + " | ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Render and depth-noise speed probe: prints seconds per frame; asserts nothing.

    python benchmarks/bench_render.py [--repeats 5] [--renderers egl tiny]

Scene: a table plane and a few boxes in front of the default (tilted D435-like)
camera. Each renderer gets its own World (PyBullet routes every render of a
client through the EGL plugin once it is loaded, so one client cannot time both);
the EGL World is created first and closed before the TinyRenderer one, and the
first (warm-up) frame is reported separately. Noise models are timed on the
EGL/tiny clean depth of the same scene at each resolution.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np

from sbgrasp.sim.camera import Camera, CameraConfig, d435_640x360, d435_1280x720
from sbgrasp.sim.renderer import prepare_renderer
from sbgrasp.sim.noise import NOISE_MODELS, apply_noise
from sbgrasp.sim.world import World, matrix_to_pos_quat

RESOLUTIONS = {"640x360": d435_640x360(), "1280x720": d435_1280x720()}


def build_scene(world: World) -> None:
    pb = world.pb

    def box(pos, half, yaw=0.0, rgba=(0.8, 0.4, 0.2, 1.0)):
        T = np.eye(4)
        c, s = np.cos(yaw), np.sin(yaw)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:3, 3] = pos
        p, q = matrix_to_pos_quat(T)
        vs = pb.createVisualShape(pb.GEOM_BOX, halfExtents=list(half), rgbaColor=list(rgba))
        pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vs,
                           basePosition=p, baseOrientation=q)

    box((0.5, 0.0, -0.01), (1.0, 1.0, 0.01), rgba=(0.6, 0.6, 0.6, 1.0))  # table, top at z = 0
    for i, (x, y, h) in enumerate([(0.42, -0.1, 0.04), (0.55, 0.08, 0.025), (0.5, 0.0, 0.06),
                                   (0.6, -0.05, 0.03), (0.4, 0.1, 0.05)]):
        box((x, y, h), (0.03, 0.02, h), yaw=0.5 * i, rgba=(0.2 + 0.15 * i, 0.5, 0.8 - 0.1 * i, 1.0))


def time_renderer(renderer: str, repeats: int) -> dict[str, dict]:
    results = {}
    with World() as world:
        try:
            used = prepare_renderer(world, renderer)  # before any body: EGL only sees later bodies
        except RuntimeError as exc:
            print(f"  {renderer}: unavailable ({exc})")
            return results
        build_scene(world)
        for res, intr in RESOLUTIONS.items():
            cam = Camera(world, CameraConfig(intrinsics=intr, renderer=renderer, noise="none"))
            first = cam.render().render_time_s
            times = [cam.render().render_time_s for _ in range(repeats)]
            depth = cam.render_clean()[0]
            results[res] = dict(renderer=used, first=first, times=times, depth=depth)
            print(f"  {renderer:5s} {res:9s} first {first * 1e3:8.1f} ms   "
                  f"median {statistics.median(times) * 1e3:8.1f} ms   min {min(times) * 1e3:8.1f} ms"
                  f"   ({used}, {repeats} frames, {np.mean(depth > 0) * 100:.0f}% pixels with depth)")
    return results


def time_noise(depth_by_res: dict[str, np.ndarray], repeats: int) -> None:
    for res, depth in depth_by_res.items():
        intr = RESOLUTIONS[res]
        for name in NOISE_MODELS:
            rng = np.random.default_rng(0)
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                out = apply_noise(name, depth, intr, rng)
                times.append(time.perf_counter() - t0)
            holes = np.mean((out == 0) & (depth > 0)) * 100
            print(f"  {name:6s} {res:9s} median {statistics.median(times) * 1e3:8.1f} ms   "
                  f"min {min(times) * 1e3:8.1f} ms   (new holes {holes:.1f}% of pixels)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--renderers", nargs="+", default=["egl", "tiny"], choices=["egl", "tiny"])
    args = parser.parse_args()
    print(f"bench_render: python {platform.python_version()}, {platform.machine()}, "
          f"{__import__('os').cpu_count()} CPUs")
    print("render time per frame (getCameraImage + buffer conversion):")
    depth_by_res = {}
    for renderer in args.renderers:
        for res, r in time_renderer(renderer, args.repeats).items():
            depth_by_res.setdefault(res, r["depth"])
    print("noise model time per frame:")
    time_noise(depth_by_res, args.repeats)


if __name__ == "__main__":
    main()

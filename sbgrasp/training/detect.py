"""``sbgrasp detect``: one observation -> grasps (``grasps.npy``) + a Figure-7-style picture (``grasps.png``).

The picture draws the top grasps as gripper outlines (two fingers, the palm and the
approach stub, projected with the intrinsics) on the RGB image (or the depth image as grey
when there is no RGB), coloured by width class: small (< 0.04 m) red, medium (< 0.07 m)
green, large blue.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sbgrasp.core.camera import CameraIntrinsics
from sbgrasp.grasp import DEPTH, HEIGHT, ROT, SCORE, TRANS, WIDTH, width_class

CLASS_COLOURS = {0: (230, 40, 40), 1: (40, 200, 60), 2: (50, 90, 240)}
CLASS_NAMES = {0: "small", 1: "medium", 2: "large"}
FINGER_LENGTH_M = 0.04
STUB_M = 0.04
MIN_DRAW_Z_M = 1e-6  # outline points behind the camera are projected from this depth


def gripper_segments(g: np.ndarray) -> np.ndarray:
    """(k, 2, 3) camera-frame line segments of one grasp row's gripper outline."""
    R = g[ROT].reshape(3, 3)
    t = g[TRANS]
    w, d = float(g[WIDTH]), float(g[DEPTH])
    tip, base = d, d - FINGER_LENGTH_M
    pts = {
        "lt": (tip, -w / 2), "lb": (base, -w / 2), "rt": (tip, w / 2), "rb": (base, w / 2),
        "s0": (base, 0.0), "s1": (base - STUB_M, 0.0),
    }
    P = {k: t + R @ np.array([x, y, 0.0]) for k, (x, y) in pts.items()}
    segs = [("lt", "lb"), ("rt", "rb"), ("lb", "rb"), ("s0", "s1")]
    return np.array([[P[a], P[b]] for a, b in segs])


def draw_grasps(image: np.ndarray, grasps: np.ndarray, K: np.ndarray, top: int = 20, thickness: int = 2):
    """A PIL image of ``image`` (H, W, 3 uint8) with the first ``top`` grasps drawn (best drawn last)."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(np.ascontiguousarray(image[..., :3]).astype(np.uint8))
    dr = ImageDraw.Draw(im)
    intr = CameraIntrinsics.from_K(K, width=im.width, height=im.height)
    sel = np.asarray(grasps).reshape(-1, 17)[:top]
    for g in sel[::-1]:
        col = CLASS_COLOURS[int(width_class(g[WIDTH]))]
        for a, b in intr.project(gripper_segments(g), min_z_m=MIN_DRAW_Z_M):
            dr.line([tuple(a), tuple(b)], fill=col, width=thickness)
    # legend
    for i, (c, name) in enumerate(CLASS_NAMES.items()):
        dr.rectangle([6, 6 + 14 * i, 16, 16 + 14 * i], fill=CLASS_COLOURS[c])
        dr.text((20, 5 + 14 * i), f"{name}", fill=(255, 255, 255))
    return im


def _depth_image(depth: np.ndarray) -> np.ndarray:
    d = np.asarray(depth, dtype=np.float64)
    valid = d > 0
    if valid.any():
        lo, hi = np.percentile(d[valid], [1, 99])
        g = np.clip((hi - d) / max(hi - lo, 1e-6), 0, 1) * 255
    else:
        g = np.zeros_like(d)
    g[~valid] = 0
    return np.repeat(g[..., None], 3, axis=2).astype(np.uint8)


def fresh_observation(scene_seed: int, clutter: bool) -> tuple[dict, tuple, tuple]:
    """A rendered observation of a new scene (gymnasium env, ``with_rgb=True``) and its workspace box."""
    import gymnasium

    import sbgrasp  # noqa: F401  (registers the envs)

    env_id = "sbgrasp/ClutterGrasp-v0" if clutter else "sbgrasp/IsolatedGrasp-v0"
    env = gymnasium.make(env_id, with_rgb=True)
    try:
        obs, _ = env.reset(seed=int(scene_seed))
        lo, hi = env.unwrapped.workspace_box()
        obs = {k: np.asarray(v) for k, v in obs.items()}
    finally:
        env.close()
    return obs, lo, hi


def run_detect(detector: str, out, observation=None, scene_seed=None, clutter=False, top: int = 20,
               collision_detection: bool = True, threads: int = 1) -> dict:
    import torch

    from sbgrasp.detectors.base import DetectorInput
    from sbgrasp.detectors.registry import load_detector
    from sbgrasp.grasp import save_grasps

    torch.set_num_threads(max(1, int(threads)))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    kw = {}
    if observation is not None:
        z = np.load(observation, allow_pickle=False)
        obs = {k: z[k] for k in z.files}
        for k in ("workspace_min_m", "workspace_max_m"):
            if k in obs:
                kw[k] = tuple(float(x) for x in obs[k])
    else:
        obs, lo, hi = fresh_observation(scene_seed, clutter)
        kw = {"workspace_min_m": lo, "workspace_max_m": hi}
        np.savez_compressed(out / "observation.npz", **obs, workspace_min_m=np.asarray(lo),
                            workspace_max_m=np.asarray(hi))
    inp = DetectorInput.from_observation(obs, **kw)
    learned = detector in ("baseline", "full", "full+fs", "full+obs")
    det = load_detector(detector, **({"collision_detection": collision_detection} if learned else {}))
    grasps = det.detect(inp)
    save_grasps(out / "grasps.npy", grasps)
    img = obs.get("rgb")
    img = np.asarray(img) if img is not None else _depth_image(obs["depth"])
    draw_grasps(img, grasps, np.asarray(obs["intrinsics"], dtype=np.float64), top=top).save(out / "grasps.png")
    cls = width_class(grasps[:top, WIDTH]) if len(grasps) else np.zeros(0, int)
    info = {"detector": detector, "grasps": int(len(grasps)), "top": int(min(top, len(grasps))),
            "top_width_classes": {CLASS_NAMES[c]: int((cls == c).sum()) for c in CLASS_NAMES},
            "best_score": float(grasps[0, SCORE]) if len(grasps) else None,
            "timing_s": getattr(det.inner, "last_timing", None)}
    (out / "detect.json").write_text(json.dumps(info, indent=1))
    print(f"[detect] {detector}: {len(grasps)} grasps -> {out / 'grasps.npy'}, picture {out / 'grasps.png'}")
    return info

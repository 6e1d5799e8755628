"""Offscreen trial videos: a third-person view of the arm and the scene, the proposed grasp drawn
as a gripper outline, the outcome as a caption. MP4 (H.264) through imageio-ffmpeg, frames
streamed to the encoder as they are rendered (nothing piles up in memory).

Frames are taken every ``1 / fps`` simulated seconds, so the video runs at real time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

VIDEO_MODES = ("none", "failures", "all")


def gripper_outline_world(grasp_row: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """3-D line segments (world frame) of the gripper for a 17-float grasp in the world frame."""
    w, depth = float(grasp_row[1]), float(grasp_row[3])
    R = np.asarray(grasp_row[4:13]).reshape(3, 3)
    t = np.asarray(grasp_row[13:16])
    back = depth - 0.06
    palm = back - 0.02
    tail = palm - 0.06
    half = w / 2
    pts = {
        "lt": (depth, half, 0), "lb": (back, half, 0), "rt": (depth, -half, 0), "rb": (back, -half, 0),
        "pl": (palm, half, 0), "pr": (palm, -half, 0), "tc": (palm, 0, 0), "te": (tail, 0, 0),
    }
    P = {k: R @ np.array(v) + t for k, v in pts.items()}
    return [(P["lt"], P["lb"]), (P["rt"], P["rb"]), (P["lb"], P["rb"]), (P["lb"], P["pl"]), (P["rb"], P["pr"]),
            (P["pl"], P["pr"]), (P["tc"], P["te"])]


def draw_overlay(rgb: np.ndarray, segments_px: list, caption: str, colour=(255, 60, 30)) -> np.ndarray:
    """Draw 2-D line segments and a caption bar on a copy of ``rgb``."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(rgb)
    d = ImageDraw.Draw(img)
    for (u0, v0), (u1, v1) in segments_px:
        d.line([(u0, v0), (u1, v1)], fill=colour, width=2)
    if caption:
        d.rectangle([0, 0, img.width, 14], fill=(0, 0, 0))
        d.text((4, 1), caption, fill=(255, 255, 255))
    return np.asarray(img)


class TrialRecorder:
    """Records one trial. ``keep``: "all" or "failures" (the file is deleted after a clean trial)."""

    def __init__(self, video_dir, spec, keep: str = "all", fps: float = 8.0, size=(320, 240)):
        if keep not in VIDEO_MODES or keep == "none":
            raise ValueError(f"keep must be 'all' or 'failures', got {keep!r}")
        self.dir = Path(video_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.spec = spec
        self.keep = keep
        self.fps = float(fps)
        self.size = size
        self.path: str | None = None
        self._file = self.dir / f"trial{spec.index:04d}.mp4"
        self._writer = None
        self._camera = None
        self._next_t = 0.0
        self._segments = []
        self._caption = ""
        self._attempt = -1
        self.frames = 0
        self.render_s = 0.0
        self._env = None

    # ------------------------------------------------------------------ encoder
    def _open(self) -> None:
        import imageio_ffmpeg

        self._writer = imageio_ffmpeg.write_frames(
            str(self._file), self.size, fps=self.fps, codec="libx264", pix_fmt_out="yuv420p",
            quality=5, macro_block_size=8, ffmpeg_log_level="error")
        self._writer.send(None)

    def _camera_for(self, genv):
        if self._camera is None or self._camera.world is not genv.cell.world:
            from sbgrasp.envs.grasp_env import viewer_camera_config
            from sbgrasp.sim.camera import Camera

            cfg = viewer_camera_config(genv.cell_config)
            cfg = cfg.replace(intrinsics=cfg.intrinsics.resized(*self.size))
            self._camera = Camera(genv.cell.world, cfg)
        return self._camera

    def _frame(self, world) -> None:
        import time

        t0 = time.perf_counter()
        cam = self._camera
        rgb = cam.render(None).rgb
        segs = []
        if self._segments:
            from sbgrasp.sim.camera import points_world_to_cam, project_points

            for a, b in self._segments:
                pc = points_world_to_cam(np.stack([a, b]), cam.T_world_cam)
                if np.all(pc[:, 2] > 0.05):
                    uv = project_points(pc, cam.config.intrinsics)
                    segs.append((tuple(uv[0]), tuple(uv[1])))
        self._writer.send(np.ascontiguousarray(draw_overlay(rgb, segs, self._caption)))
        self.frames += 1
        self.render_s += time.perf_counter() - t0

    def _hook(self, world) -> None:
        if world.sim_time_s + 1e-9 >= self._next_t:
            self._next_t = world.sim_time_s + 1.0 / self.fps
            self._frame(world)

    # ------------------------------------------------------------------ attempt hooks
    def begin_attempt(self, genv, grasp_world_row) -> None:
        if self._writer is None:
            self._open()
        self._env = genv
        self._camera_for(genv)
        self._attempt += 1
        self._segments = gripper_outline_world(np.asarray(grasp_world_row))
        self._caption = f"trial {self.spec.index}  attempt {self._attempt}  width {grasp_world_row[1] * 1000:.0f} mm"
        self._next_t = genv.cell.world.sim_time_s
        self._frame(genv.cell.world)
        genv.cell.world.step_hooks.append(self._hook)

    def end_attempt(self, outcome: str) -> None:
        world = self._env.cell.world
        if self._hook in world.step_hooks:
            world.step_hooks.remove(self._hook)
        self._caption = f"trial {self.spec.index}  attempt {self._attempt}: {outcome.upper()}"
        for _ in range(max(1, int(self.fps // 2))):  # hold the verdict for half a second
            self._frame(world)

    def finish(self, success: bool, all_removed: bool) -> str | None:
        """Close the file; keep it unless keep == "failures" and the trial went cleanly."""
        if self._writer is None:
            return None
        self._writer.close()
        self._writer = None
        if self.keep == "failures" and success and all_removed:
            self._file.unlink(missing_ok=True)
            self.path = None
            return None
        self.path = str(self._file)
        return self.path

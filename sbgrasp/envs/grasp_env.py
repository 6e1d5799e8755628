"""Gymnasium environments: ``sbgrasp/IsolatedGrasp-v0`` and ``sbgrasp/ClutterGrasp-v0``.

Observation (Dict):
  depth       float32 (H, W), metres along the optical axis, 0 = no reading (noisy per ``noise``)
  intrinsics  float32 (3, 3), pinhole K in pixels
  cam_pose    float32 (4, 4), T_world_cam (OpenCV camera: x right, y down, z forward)
  rgb         uint8 (H, W, 3)            [only with ``with_rgb=True``]
  segmentation int32 (H, W), body ids    [only with ``with_segmentation=True``]

Action: one grasp, ``Box(11,)`` float32 =
  [tx, ty, tz,  ax, ay, az,  cx, cy, cz,  width, depth]
  translation (m) of the grasp point; approach direction (gripper x) and closing
  direction (gripper y), orthonormalised by Gram-Schmidt (the 6-D rotation form);
  width (m, 0..0.10) and depth (m, 0..0.04) as in GraspNet. The frame is the
  camera frame by default (``action_frame="world"`` for the world frame).
  ``step`` also takes a 17-float GraspNet row or a :class:`sbgrasp.grasp.Grasp`
  (their 3x3 rotation must be orthonormal). Malformed actions raise
  :class:`sbgrasp.grasp.GraspFormatError` and leave the environment usable.

Reward 1 for a successful grasp, else 0. ``terminated`` when the table is clear;
``truncated`` after ``max_attempts`` (8 for clutter, 1 for isolated). ``info``
carries the outcome code, the lifted object's name and the counts.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sbgrasp.grasp import MAX_WIDTH_M, Grasp, GraspFormatError, validate_grasp_array
from sbgrasp.sim.attempt import execute_grasp
from sbgrasp.sim.camera import Camera, CameraConfig
from sbgrasp.sim.cell import Cell, CellConfig
from sbgrasp.sim.scenes import SceneBuilder, SceneConfig

ACTION_DIM = 11
MAX_DEPTH_M = 0.04


def rotation_from_6d(approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """Gram-Schmidt: x = approach/|approach|, y = closing minus its x part, normalised, z = x cross y."""
    a = np.asarray(approach, dtype=np.float64)
    b = np.asarray(closing, dtype=np.float64)
    na = np.linalg.norm(a)
    if not np.isfinite(na) or na < 1e-6:
        raise GraspFormatError("action: the approach vector is zero or non-finite")
    x = a / na
    y = b - x * float(np.dot(b, x))
    ny = np.linalg.norm(y)
    if ny < 1e-6:
        raise GraspFormatError("action: the closing vector is parallel to the approach vector")
    y = y / ny
    return np.stack([x, y, np.cross(x, y)], axis=1)


def grasp_from_action(action: Any) -> Grasp:
    """Parse an action (11-vector, 17-float GraspNet row or Grasp) into a validated Grasp."""
    if isinstance(action, Grasp):
        return Grasp.from_array(action.to_array())
    arr = np.asarray(action, dtype=np.float64).reshape(-1)
    if arr.shape[0] == 17:
        return Grasp.from_array(arr)
    if arr.shape[0] != ACTION_DIM:
        raise GraspFormatError(
            f"action must have {ACTION_DIM} values [t(3), approach(3), closing(3), width, depth] "
            f"or be a 17-float GraspNet row, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise GraspFormatError("action has non-finite values")
    width, depth = float(arr[9]), float(arr[10])
    if not 0.0 <= width <= MAX_WIDTH_M + 1e-9:
        raise GraspFormatError(f"action: width {width:.4f} m is outside [0, {MAX_WIDTH_M}] m")
    if not 0.0 <= depth <= MAX_DEPTH_M + 1e-9:
        raise GraspFormatError(f"action: depth {depth:.4f} m is outside [0, {MAX_DEPTH_M}] m")
    R = rotation_from_6d(arr[3:6], arr[6:9])
    return Grasp(rotation=R, translation=arr[:3].copy(), width=width, depth=depth)


def viewer_camera_config(cell_config: CellConfig) -> CameraConfig:
    """Third-person colour view of the arm and the scene for ``render()`` and videos."""
    cx, cy, cz = cell_config.workspace_centre_m
    return CameraConfig(
        intrinsics=cell_config.camera.intrinsics.resized(480, 360),
        position_m=(cx + 0.42, cy + 0.48, cz + 0.42), target_m=(cx - 0.05, cy - 0.05, cz + 0.06),
        up=(0.0, 0.0, 1.0), noise="none", with_rgb=True, with_segmentation=False,
        renderer=cell_config.camera.renderer,
    )


class GraspEnv(gym.Env):
    """Shared machinery of the isolated and clutter environments."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}
    scene_kind = "clutter"

    def __init__(
        self,
        *,
        objects: list[str] | tuple[str, ...] | None = None,
        num_objects: int | tuple[int, int] = (5, 6),
        layout: str = "pile",
        pose_index: int | None = None,
        noise: str | None = None,
        camera: CameraConfig | dict | None = None,
        cell_config: CellConfig | dict | None = None,
        max_attempts: int | None = None,
        with_rgb: bool = False,
        with_segmentation: bool = False,
        action_frame: str = "camera",
        render_mode: str | None = None,
        catalogue=None,
    ):
        super().__init__()
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if action_frame not in ("camera", "world"):
            raise ValueError(f"action_frame must be 'camera' or 'world', got {action_frame!r}")
        self.render_mode = render_mode
        self.action_frame = action_frame
        if isinstance(cell_config, dict):
            cell_config = CellConfig.from_dict(cell_config)
        cfg = cell_config or CellConfig()
        if isinstance(camera, dict):
            camera = CameraConfig.from_dict(camera)
        cam = camera or cfg.camera
        cam = cam.replace(with_rgb=with_rgb, with_segmentation=True)
        if noise is not None:
            cam = cam.replace(noise=noise, noise_params={})
        self.cell_config = CellConfig(**{**cfg.__dict__, "camera": cam})
        self.with_rgb, self.with_segmentation = with_rgb, with_segmentation
        if isinstance(num_objects, int):
            num_objects = (num_objects, num_objects)
        self.scene_config = SceneConfig(
            kind=self.scene_kind, object_pool=tuple(objects) if objects else None,
            num_objects=tuple(num_objects), layout=layout)
        self.pose_index = pose_index
        self.max_attempts = int(max_attempts if max_attempts is not None else (1 if self.scene_kind == "isolated" else 8))
        self.cell = Cell(self.cell_config)
        self.builder = SceneBuilder(self.cell, catalogue)
        if self.scene_kind == "isolated":
            pool = list(objects or self.builder.catalogue.names(scale_class="GSS"))
            for n in pool:
                self.builder.catalogue.get(n)
            self._isolated_pool = sorted(pool)
        self._viewer: Camera | None = None
        self._rehearsal = None  # sbgrasp.sim.rehearsal.Rehearsal, built on the first probe()
        self._scene = None
        self._last_grasp_world: Grasp | None = None
        K = cam.intrinsics
        H, W = K.height, K.width
        obs = {
            "depth": spaces.Box(0.0, np.float32(cam.far_m), (H, W), np.float32),
            "intrinsics": spaces.Box(-np.inf, np.inf, (3, 3), np.float32),
            "cam_pose": spaces.Box(-np.inf, np.inf, (4, 4), np.float32),
        }
        if with_rgb:
            obs["rgb"] = spaces.Box(0, 255, (H, W, 3), np.uint8)
        if with_segmentation:
            obs["segmentation"] = spaces.Box(-1, np.iinfo(np.int32).max, (H, W), np.int32)
        self.observation_space = spaces.Dict(obs)
        low = np.array([-2, -2, -2] + [-1] * 6 + [0.0, 0.0], dtype=np.float32)
        high = np.array([2, 2, 2] + [1] * 6 + [MAX_WIDTH_M, MAX_DEPTH_M], dtype=np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self._seed = 0
        self._obs_count = 0
        self.last_attempt = None
        self.attempts = 0
        self.successes = 0
        self.removed: list[str] = []

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        scene_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        self._seed = scene_seed
        if self.scene_kind == "isolated":
            rng = np.random.default_rng([scene_seed, 1])
            name = options.get("object") or self._isolated_pool[int(rng.integers(len(self._isolated_pool)))]
            pose_index = options.get("pose_index", self.pose_index)
            if pose_index is None:
                pose_index = int(rng.integers(0, 3))
            self._scene = self.builder.build_isolated(name, pose_index=pose_index, seed=scene_seed)
        else:
            self._scene = self.builder.build_clutter(scene_seed, self.scene_config)
        self.objects_placed = len(self._scene.objects)
        self.attempts = 0
        self.successes = 0
        self.removed = []
        self._obs_count = 0
        self._last_grasp_world = None
        return self._observe(), self._info(outcome=None)

    def step(self, action):
        if self._scene is None:
            raise RuntimeError("call reset() before step()")
        grasp = grasp_from_action(action)  # raises GraspFormatError before touching the simulation
        T_world_cam = self._last_frame_T if self.action_frame == "camera" else np.eye(4)
        grasp_world = grasp.transformed(T_world_cam)
        self._last_grasp_world = grasp_world
        target = None
        if grasp.object_id >= 0 and self._scene.by_body(grasp.object_id) is not None:
            target = grasp.object_id
        before = {o.body_id: (o.name, self.cell.world.body_pose(o.body_id)[0]) for o in self._scene.objects}
        result = execute_grasp(self.cell, grasp_world, self._scene.body_ids, target=target,
                               config=self.cell_config.attempt,
                               rng=np.random.default_rng([self._seed, 2, self.attempts]))
        self.attempts += 1
        self.last_attempt = result  # AttemptResult with wall-clock timings per phase
        # how far every object the attempt did not lift moved (fallen ones included: measured before pruning)
        disturbance = [(name, float(np.linalg.norm(self.cell.world.body_pose(b)[0] - p0)))
                       for b, (name, p0) in before.items() if not (result.success and b == result.lifted_object)]
        lifted_name = None
        if result.success:
            self.successes += 1
            obj = self._scene.remove(self.cell, result.lifted_object)
            lifted_name = obj.name if obj else None
            if lifted_name:
                self.removed.append(lifted_name)
        # objects pushed off the table or into the bin by accident leave the scene too
        fallen = self._prune_fallen()
        terminated = len(self._scene.objects) == 0
        truncated = (not terminated) and self.attempts >= self.max_attempts
        obs = self._observe()
        info = self._info(outcome=result.outcome, lifted=lifted_name, result=result, fallen=fallen)
        info["disturbance_m"] = [[name, round(d, 6)] for name, d in disturbance]
        info["max_disturbance_m"] = round(max((d for _, d in disturbance), default=0.0), 6)
        return obs, float(result.success), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._viewer is None:
            self._viewer = Camera(self.cell.world, viewer_camera_config(self.cell_config))
        return self._viewer.render(np.random.default_rng(0)).rgb

    def close(self):
        if getattr(self, "_rehearsal", None) is not None:
            self._rehearsal.close()
            self._rehearsal = None
        if getattr(self, "cell", None) is not None:
            self.cell.close()
            self.cell = None

    # ------------------------------------------------------------------ helpers for harnesses
    @property
    def scene(self):
        return self._scene

    def privileged_objects(self) -> list:
        """Ground truth of the objects on the table (for privileged detectors such as the oracle)."""
        from sbgrasp.detectors.base import PrivilegedObject

        out = []
        for o in self._scene.objects:
            info = self.builder.catalogue.get(o.name)
            out.append(PrivilegedObject(name=o.name, body_id=o.body_id,
                                        T_world_obj=self.cell.world.body_pose_matrix(o.body_id),
                                        mesh_path=str(info.visual_mesh_path), scale_class=info.scale_class,
                                        mass_kg=float(info.mass_kg)))
        return out

    def to_world(self, action) -> Grasp:
        """The grasp of an action, in the world frame."""
        grasp = grasp_from_action(action)
        return grasp.transformed(self._last_frame_T) if self.action_frame == "camera" else grasp

    def is_reachable(self, action) -> bool:
        """Whether the arm has IK solutions for the action's pre-grasp, approach and grasp."""
        from sbgrasp.sim.attempt import plan_grasp

        path, _ = plan_grasp(self.cell.arm, self.to_world(action), self.cell_config.attempt,
                             self.cell.arm.joint_positions(), np.random.default_rng(0))
        return path is not None

    def probe(self) -> "SceneProbe":
        """PRIVILEGED: the scene as it is now, mirrored into a second PyBullet client, where grasps
        can be tried without touching this environment (:mod:`sbgrasp.sim.rehearsal`). Valid until
        the next ``probe()``; actions are read in this env's action frame and the last observation's
        camera pose; each try uses the IK random stream the next ``step`` will use."""
        from sbgrasp.sim.rehearsal import MirroredObject, Rehearsal

        if self._scene is None:
            raise RuntimeError("call reset() before probe()")
        if self._rehearsal is None:
            self._rehearsal = Rehearsal(self.cell_config)
        objects = [MirroredObject(o.body_id, str(self.builder.catalogue.get(o.name).urdf_path))
                   for o in self._scene.objects]
        mirrored = self._rehearsal.mirror(self.cell, objects, rng_seed=(self._seed, 2, self.attempts))
        T = self._last_frame_T if self.action_frame == "camera" else np.eye(4)
        return SceneProbe(mirrored, T)

    def nearest_object(self, action, max_distance_m: float = 0.05) -> str | None:
        """Name of the object whose visible surface is nearest the grasp point (None if none within range)."""
        g = self.to_world(action)
        frame = self._last_frame
        if frame.segmentation is None:
            return None
        pts, labels = frame.point_cloud("world", clean=True)
        best, best_d = None, max_distance_m
        for o in self._scene.objects:
            sel = pts[labels == o.body_id]
            if len(sel) == 0:
                continue
            d = float(np.min(np.linalg.norm(sel - g.translation, axis=1)))
            if d < best_d:
                best, best_d = o.name, d
        return best

    def workspace_box(self) -> tuple[tuple, tuple]:
        """(min, max) world-frame corners of the box where scene objects can be (metres)."""
        lo, hi = self.cell.workspace_bounds()
        z0 = self.cell.config.workspace_centre_m[2]
        return (float(lo[0]), float(lo[1]), float(z0)), (float(hi[0]), float(hi[1]), float(z0 + 0.35))

    def _prune_fallen(self) -> list[str]:
        fallen = []
        lo, hi = self.cell.workspace_bounds()
        for o in list(self._scene.objects):
            pos, _ = self.cell.world.body_pose(o.body_id)
            off_table = pos[2] < self.cell.config.workspace_centre_m[2] - 0.05
            outside = not (lo[0] - 0.1 <= pos[0] <= hi[0] + 0.1 and lo[1] - 0.1 <= pos[1] <= hi[1] + 0.1)
            if off_table or outside or self.cell.in_bin(o.body_id):
                fallen.append(o.name)
                self._scene.remove(self.cell, o.body_id)
        return fallen

    def observe(self) -> dict:
        """A new observation of the scene as it is (a fresh noise draw), without acting."""
        if self._scene is None:
            raise RuntimeError("call reset() before observe()")
        return self._observe()

    @property
    def last_render_s(self) -> float:
        """Wall-clock seconds the last observation took to render."""
        frame = getattr(self, "_last_frame", None)
        return float(frame.render_time_s) if frame is not None else 0.0

    def _observe(self) -> dict:
        rng = np.random.default_rng([self._seed, 3, self._obs_count])
        self._obs_count += 1
        frame = self.cell.camera.render(rng)
        self._last_frame = frame
        self._last_frame_T = frame.T_world_cam
        obs = {
            "depth": frame.depth_m.astype(np.float32),
            "intrinsics": frame.intrinsics.K.astype(np.float32),
            "cam_pose": frame.T_world_cam.astype(np.float32),
        }
        if self.with_rgb:
            obs["rgb"] = frame.rgb
        if self.with_segmentation:
            obs["segmentation"] = frame.segmentation.astype(np.int32)
        return obs

    def _info(self, outcome, lifted=None, result=None, fallen=None) -> dict:
        info = {
            "outcome": outcome,
            "lifted_object": lifted,
            "attempts": self.attempts,
            "successes": self.successes,
            "objects_placed": self.objects_placed,
            "objects_removed": len(self.removed),
            "objects_remaining": [o.name for o in self._scene.objects],
            "object_ids": {o.body_id: o.name for o in self._scene.objects},
            "scene_seed": self._seed,
            "fallen": fallen or [],
        }
        if result is not None:
            info["detail"] = result.detail
            info["sim_time_s"] = result.sim_time_s
        # wall-clock timings are not part of info (it must be reproducible): see ``last_attempt``
        return info

    def config_dict(self) -> dict:
        """Every setting of the environment (cell, physics, camera, scene), for results files."""
        return {"cell": self.cell_config.to_dict(), "scene": self.scene_config.to_dict(),
                "max_attempts": self.max_attempts, "action_frame": self.action_frame}


class SceneProbe:
    """Grasps tried on a mirror of one scene state (see :meth:`GraspEnv.probe`)."""

    def __init__(self, mirrored, T_world_action):
        self._mirrored = mirrored
        self._T = np.asarray(T_world_action, dtype=np.float64)

    @property
    def simulated(self) -> int:
        """Rehearsals run on this state so far."""
        return self._mirrored.simulated

    @property
    def wall_s(self) -> float:
        """Wall-clock seconds spent in those rehearsals."""
        return self._mirrored.wall_s

    def try_action(self, action):
        """The :class:`~sbgrasp.sim.attempt.AttemptResult` of ``action`` (11-vector, 17-float row or
        Grasp, in the env's action frame), as ``step`` reads it; raises GraspFormatError like step."""
        grasp = grasp_from_action(action)
        target = grasp.object_id if grasp.object_id >= 0 and grasp.object_id in self._mirrored.id_map else None
        return self._mirrored.try_grasp(grasp.transformed(self._T), target=target)


class IsolatedGraspEnv(GraspEnv):
    """One object of the GSS set (or ``objects``) alone on the table in a chosen resting pose."""

    scene_kind = "isolated"


class ClutterGraspEnv(GraspEnv):
    """5-6 objects (``num_objects``) from GSS and GDS (or ``objects``), piled or packed."""

    scene_kind = "clutter"

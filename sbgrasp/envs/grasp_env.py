"""Gymnasium environments: ``sbgrasp/IsolatedGrasp-v0`` and ``sbgrasp/ClutterGrasp-v0``.

One step is one grasp attempt of the simulated Diana-7 cell (:mod:`sbgrasp.sim.attempt`);
the class docstrings of :class:`IsolatedGraspEnv` and :class:`ClutterGraspEnv` give the
spaces, rewards and episode ends in gymnasium's layout.

Observation (Dict):
  depth       float32 (H, W), metres along the optical axis, 0 = no reading (noisy per ``noise``)
  intrinsics  float32 (3, 3), pinhole K in pixels
  cam_pose    float32 (4, 4), T_world_cam (OpenCV camera: x right, y down, z forward), metres
  rgb         uint8 (H, W, 3)            [only with ``with_rgb=True``]
  segmentation int32 (H, W), body ids    [only with ``with_segmentation=True``]

Action: one grasp, ``Box(11,)`` float32 =
  [tx, ty, tz,  ax, ay, az,  cx, cy, cz,  width, depth]
  translation (m) of the grasp point; approach direction (gripper x) and closing
  direction (gripper y), orthonormalised by Gram-Schmidt (the 6-D rotation form);
  width (m, 0..0.10) and depth (m, 0..0.04) as in GraspNet. The frame is the
  camera frame by default (``action_frame="world"`` for the world frame).
  ``step`` also takes a 17-float GraspNet row or a :class:`sbgrasp.grasp.Grasp`
  (their 3x3 rotation must be orthonormal with det +1). Every form meets the same
  limits (:func:`grasp_from_action`). Malformed actions raise
  :class:`sbgrasp.grasp.GraspFormatError` before the simulation is touched and leave
  the environment as it was.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sbgrasp.catalogue import POOL_SPLITS
from sbgrasp.envs.limits import DEFAULT_MAX_ATTEMPTS
from sbgrasp.grasp import (DEPTH, GRASP_ARRAY_LEN, GRASP_HEIGHT_M, HEIGHT, MAX_DEPTH_M, MAX_WIDTH_M, OBJECT_ID, ROT,
                           SCORE, TRANS, WIDTH, Grasp, GraspFormatError, as_real_array)
from sbgrasp.sim.camera import Camera, CameraConfig
from sbgrasp.sim.cell import CellConfig
from sbgrasp.sim.grasp_cell import REACHABILITY_IK_SEED, GraspCell
from sbgrasp.sim.scenes import SceneConfig, default_clutter_pool

ObsType = dict[str, np.ndarray]
ActType = np.ndarray  # step() also takes a 17-float GraspNet row or a Grasp

ACTION_DIM = 11
MAX_TRANSLATION_M = 2.0           # |t| per axis, in the action frame (the action space's bound)
DIRECTION_NORM_RANGE = (1e-6, 1e6)  # norms accepted for the 11-vector's approach / closing vectors
ROTATION_TOL = 1e-3               # max |R^T R - I| of a given 3x3 rotation (as validate_grasp_array)
WIDTH_DEPTH_TOL_M = 1e-6          # float32 stores 0.10 as 0.1000000015
INFO_KEYS = ("outcome", "is_success", "lifted_object", "attempts", "successes", "objects_placed",
             "objects_removed", "objects_remaining", "object_ids", "scene_seed", "fallen", "detail",
             "sim_time_s", "disturbance_m", "max_disturbance_m", "renderer")


def _vector_norm(v: np.ndarray) -> float:
    """Euclidean norm without overflow (1e200-sized components give 1e200, not inf)."""
    return math.hypot(*(float(x) for x in v))


def rotation_from_6d(approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """Gram-Schmidt: x = approach/|approach|, y = closing minus its x part, normalised, z = x cross y.

    Both vectors must be finite with norms in :data:`DIRECTION_NORM_RANGE` and not parallel;
    the result is checked to be orthonormal with det +1 (else :class:`GraspFormatError`)."""
    a = as_real_array(approach, "approach vector").reshape(-1)
    b = as_real_array(closing, "closing vector").reshape(-1)
    if a.shape != (3,) or b.shape != (3,):
        raise GraspFormatError("action: approach and closing vectors need 3 values each")
    lo, hi = DIRECTION_NORM_RANGE
    for name, v in (("approach", a), ("closing", b)):
        if not np.all(np.isfinite(v)):
            raise GraspFormatError(f"action: the {name} vector is non-finite")
        n = _vector_norm(v)
        if n < lo:
            raise GraspFormatError(f"action: the {name} vector is zero (norm {n:.3g} < {lo:g})")
        if n > hi:
            raise GraspFormatError(f"action: the {name} vector's norm {n:.3g} is above {hi:g}")
    x = a / _vector_norm(a)
    bn = b / _vector_norm(b)
    y = bn - x * float(np.dot(bn, x))
    ny = float(np.linalg.norm(y))
    if ny < 1e-6:
        raise GraspFormatError("action: the closing vector is parallel to the approach vector")
    y = y / ny
    R = np.stack([x, y, np.cross(x, y)], axis=1)
    _check_rotation(R, tol=1e-9)
    return R


def _check_rotation(R: np.ndarray, tol: float) -> None:
    with np.errstate(all="ignore"):  # huge entries overflow to inf / nan: refused below all the same
        err = float(np.abs(R.T @ R - np.eye(3)).max())
        det = float(np.linalg.det(R))
    if not (err <= tol and det > 0):
        raise GraspFormatError(f"action: rotation is not a proper rotation matrix "
                               f"(max |R^T R - I| = {err:.3g}, det = {det:.3g})")


def _grasp_from_row(row: np.ndarray) -> Grasp:
    """The limits every action form meets, checked on its 17-float row (action frame, metres)."""
    if not np.all(np.isfinite(row)):
        raise GraspFormatError("action has non-finite values")
    width, depth = float(row[WIDTH]), float(row[DEPTH])
    if not 0.0 <= width <= MAX_WIDTH_M + WIDTH_DEPTH_TOL_M:
        raise GraspFormatError(f"action: width {width:.4g} m is outside [0, {MAX_WIDTH_M}] m")
    if not 0.0 <= depth <= MAX_DEPTH_M + WIDTH_DEPTH_TOL_M:
        raise GraspFormatError(f"action: depth {depth:.4g} m is outside [0, {MAX_DEPTH_M}] m")
    t = row[TRANS]
    if np.any(np.abs(t) > MAX_TRANSLATION_M):
        raise GraspFormatError(f"action: translation {np.array2string(t, precision=4)} m is outside "
                               f"[-{MAX_TRANSLATION_M}, {MAX_TRANSLATION_M}] m per axis")
    R = row[ROT].reshape(3, 3)
    _check_rotation(R, ROTATION_TOL)
    oid = float(row[OBJECT_ID])
    if oid != round(oid) or abs(oid) >= 2**31:
        raise GraspFormatError(f"action: object_id {oid:g} is not a body id (an integer, -1 for none)")
    return Grasp(rotation=R.copy(), translation=t.copy(), width=width, depth=depth, score=float(row[SCORE]),
                 height=float(row[HEIGHT]), object_id=int(oid))


def grasp_from_action(action: Any) -> Grasp:
    """Parse an action into a validated Grasp (in the action frame).

    Forms: the 11-vector ``[t(3), approach(3), closing(3), width, depth]``, a 17-float
    GraspNet row (shape (17,) or (1, 17); also (1, 11)) or a :class:`Grasp`. All meet one set
    of limits: finite; translation within +-:data:`MAX_TRANSLATION_M` m per axis; width in
    [0, MAX_WIDTH_M] m; depth in [0, MAX_DEPTH_M] m; a proper rotation (orthonormal within
    :data:`ROTATION_TOL`, det +1); an integral object id. Anything else raises
    :class:`GraspFormatError` with the reason.
    """
    if isinstance(action, Grasp):
        return _grasp_from_row(action.to_array())
    arr = as_real_array(action, "action")
    if arr.ndim == 2 and arr.shape[0] == 1:
        arr = arr[0]
    if arr.ndim != 1 or arr.shape[0] not in (ACTION_DIM, GRASP_ARRAY_LEN):
        raise GraspFormatError(
            f"action must have {ACTION_DIM} values [t(3), approach(3), closing(3), width, depth] "
            f"or be a {GRASP_ARRAY_LEN}-float GraspNet row, got shape {arr.shape}")
    if arr.shape[0] == GRASP_ARRAY_LEN:
        return _grasp_from_row(arr.copy())
    if not np.all(np.isfinite(arr)):
        raise GraspFormatError("action has non-finite values")
    row = np.zeros(GRASP_ARRAY_LEN)
    row[SCORE], row[WIDTH], row[HEIGHT], row[DEPTH] = 1.0, arr[9], GRASP_HEIGHT_M, arr[10]
    row[ROT] = rotation_from_6d(arr[3:6], arr[6:9]).reshape(9)
    row[TRANS] = arr[:3]
    row[OBJECT_ID] = -1
    return _grasp_from_row(row)


def viewer_camera_config(cell_config: CellConfig) -> CameraConfig:
    """Third-person colour view of the arm and the scene for ``render()`` and videos."""
    cx, cy, cz = cell_config.workspace_centre_m
    return CameraConfig(
        intrinsics=cell_config.camera.intrinsics.resized(480, 360),
        position_m=(cx + 0.42, cy + 0.48, cz + 0.42), target_m=(cx - 0.05, cy - 0.05, cz + 0.06),
        up=(0.0, 0.0, 1.0), noise="none", with_rgb=True, with_segmentation=False,
        renderer=cell_config.camera.renderer,
    )


def _check_index(value, what: str) -> int | None:
    """A non-negative integer (not a bool) or None; ValueError otherwise."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{what} must be a non-negative integer or None, got {value!r}")
    return int(value)


def _config(value, cls, what: str):
    if value is None or isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        return cls.from_dict(dict(value))
    raise ValueError(f"{what} must be a {cls.__name__}, a dict or None, got a {type(value).__name__}")


class GraspEnv(gym.Env[ObsType, ActType]):
    """Shared machinery of :class:`IsolatedGraspEnv` and :class:`ClutterGraspEnv` (see their docstrings).

    A thin client of its :class:`~sbgrasp.sim.grasp_cell.GraspCell` (``grasp_cell``), which
    holds the scene and its counters: ``step`` parses the action, plans it once
    (``grasp_cell.plan``), executes that plan (``grasp_cell.execute``) and observes.

    What differs between the two envs is in the scene hooks each one overrides:
    :meth:`_check_scene_arguments` (the constructor arguments it refuses), :meth:`_default_pool`
    and :meth:`_accept_pool` (its object pool) and :meth:`_reset_scene` (the scene a reset
    builds); ``scene_kind`` names its scene kind (:class:`~sbgrasp.sim.scenes.SceneConfig`'s
    ``kind``, the key of its default attempt budget). The base class is not an environment by itself.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}
    scene_kind: str = ""                 # "isolated" or "clutter", set by each env
    reset_options: tuple[str, ...] = ()  # the keys ``reset(options=...)`` takes
    budget_is_terminal = False           # True: the last attempt terminates; False: it truncates
    _closed = False
    grasp_cell: GraspCell | None = None

    def __init__(
        self,
        *,
        objects: list[str] | tuple[str, ...] | None = None,
        num_objects: int | tuple[int, int] | None = None,
        layout: str | None = None,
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
        name = type(self).__name__
        self._check_scene_arguments(num_objects=num_objects, layout=layout, pose_index=pose_index)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if action_frame not in ("camera", "world"):
            raise ValueError(f"action_frame must be 'camera' or 'world', got {action_frame!r}")
        for arg, value in (("with_rgb", with_rgb), ("with_segmentation", with_segmentation)):
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"{arg} must be True or False, got {value!r}")
        if objects is not None and (isinstance(objects, str) or not isinstance(objects, (list, tuple))
                                    or not objects or not all(isinstance(n, str) for n in objects)):
            raise ValueError(f"objects must be a non-empty list of object names, got {objects!r}")
        if max_attempts is None:
            max_attempts = DEFAULT_MAX_ATTEMPTS[self.scene_kind]
        if isinstance(max_attempts, (bool, np.bool_)) or not isinstance(max_attempts, (int, np.integer)) \
                or max_attempts < 1:
            raise ValueError(f"max_attempts must be a positive integer, got {max_attempts!r}")
        if num_objects is None:
            num_objects = (5, 6)
        if isinstance(num_objects, (int, np.integer)) and not isinstance(num_objects, (bool, np.bool_)):
            num_objects = (int(num_objects), int(num_objects))
        if not (isinstance(num_objects, (list, tuple)) and len(num_objects) == 2
                and all(isinstance(n, (int, np.integer)) and not isinstance(n, (bool, np.bool_)) for n in num_objects)):
            raise ValueError(f"num_objects must be an integer or (min, max) integers, got {num_objects!r}")
        self.render_mode = render_mode
        self.action_frame = action_frame
        self.pose_index = _check_index(pose_index, "pose_index")
        self.max_attempts = int(max_attempts)
        cfg = _config(cell_config, CellConfig, "cell_config") or CellConfig()
        cam = _config(camera, CameraConfig, "camera") or cfg.camera
        cam = cam.replace(with_rgb=bool(with_rgb), with_segmentation=True)
        if noise is not None:
            cam = cam.replace(noise=noise, noise_params={})
        self.cell_config = CellConfig(**{**cfg.__dict__, "camera": cam})
        self.with_rgb, self.with_segmentation = bool(with_rgb), bool(with_segmentation)
        self.scene_config = SceneConfig(
            kind=self.scene_kind, object_pool=tuple(objects) if objects else None,
            num_objects=tuple(num_objects), layout=layout or "pile")
        self.grasp_cell = GraspCell(self.cell_config, catalogue)
        try:
            cat = self.builder.catalogue
            pool = list(objects or self._default_pool(cat))
            for n in pool:
                cat.get(n)  # unknown names fail here, with close matches
            if not pool:
                raise ValueError(f"{name}: the object pool is empty (no objects in the catalogue?)")
            self._accept_pool(pool)
        except BaseException:
            self.close()
            raise
        self._viewer: Camera | None = None
        self._last_grasp_world: Grasp | None = None
        self._episode_over = False
        K = cam.intrinsics
        H, W = K.height, K.width
        k_high = np.float32(10.0 * max(W, H, float(np.abs(K.K).max())))
        pose_low = np.full((4, 4), -1.001, dtype=np.float32)  # rotation entries and the (0 0 0 1) row
        pose_high = -pose_low
        pose_low[:3, 3], pose_high[:3, 3] = -100.0, 100.0  # the camera position, metres
        obs = {
            "depth": spaces.Box(0.0, np.float32(cam.far_m), (H, W), np.float32),
            "intrinsics": spaces.Box(np.float32(0.0), k_high, (3, 3), np.float32),
            "cam_pose": spaces.Box(pose_low, pose_high, dtype=np.float32),
        }
        if with_rgb:
            obs["rgb"] = spaces.Box(0, 255, (H, W, 3), np.uint8)
        if with_segmentation:
            obs["segmentation"] = spaces.Box(-1, np.iinfo(np.int32).max, (H, W), np.int32)
        self.observation_space = spaces.Dict(obs)
        t = MAX_TRANSLATION_M
        low = np.array([-t, -t, -t] + [-1] * 6 + [0.0, 0.0], dtype=np.float32)
        high = np.array([t, t, t] + [1] * 6 + [MAX_WIDTH_M, MAX_DEPTH_M], dtype=np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)

    # the scene's state lives in the cell core
    @property
    def cell(self):
        """The simulated cell (:class:`~sbgrasp.sim.cell.Cell`: world, arm, gripper, camera); None after close."""
        return self.grasp_cell.cell if self.grasp_cell is not None else None

    @property
    def builder(self):
        return self.grasp_cell.builder if self.grasp_cell is not None else None

    @property
    def _scene(self):
        return self.grasp_cell.scene if self.grasp_cell is not None else None

    @property
    def _seed(self) -> int:
        return self.grasp_cell.seed if self.grasp_cell is not None else 0

    @property
    def attempts(self) -> int:
        """Attempts executed in this episode."""
        return self.grasp_cell.attempts if self.grasp_cell is not None else 0

    @property
    def successes(self) -> int:
        return self.grasp_cell.successes if self.grasp_cell is not None else 0

    @property
    def objects_placed(self) -> int:
        return self.grasp_cell.objects_placed if self.grasp_cell is not None else 0

    @property
    def removed(self) -> list[str]:
        """Names of the objects lifted out of the scene, in order."""
        return self.grasp_cell.removed if self.grasp_cell is not None else []

    @property
    def last_attempt(self):
        """The last step's :class:`~sbgrasp.sim.attempt.AttemptResult` (wall-clock timings per phase)."""
        return self.grasp_cell.last_result if self.grasp_cell is not None else None

    @property
    def _last_frame(self):
        return self.grasp_cell.last_frame if self.grasp_cell is not None else None

    @property
    def _last_frame_T(self):
        return self._last_frame.T_world_cam

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[ObsType, dict]:
        self._require_open("reset")
        if seed is not None and (isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer))
                                 or seed < 0):
            raise ValueError(f"seed must be None or a non-negative integer, got {seed!r}")
        options = self._check_options(options)  # before anything changes: a refused reset keeps the episode
        super().reset(seed=seed)
        scene_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        self._reset_scene(scene_seed, options)
        self._last_grasp_world = None
        self._episode_over = False
        return self._observe(), self._info(outcome=None)

    # ------------------------------------------------------------------ the scene hooks (each env's own)
    def _check_scene_arguments(self, *, num_objects, layout, pose_index) -> None:
        """ValueError for a constructor argument of the other env (this one would ignore or misread it)."""
        raise NotImplementedError(f"{type(self).__name__}: GraspEnv is the shared base; "
                                  "make an IsolatedGraspEnv or a ClutterGraspEnv")

    def _default_pool(self, catalogue) -> list[str]:
        """The object names to draw from when the constructor's ``objects`` is None."""
        raise NotImplementedError

    def _accept_pool(self, pool: list[str]) -> None:
        """Take the object pool (known names, not empty), or ValueError where it cannot serve."""
        raise NotImplementedError

    def _reset_scene(self, scene_seed: int, options: dict) -> None:
        """Build the scene of ``scene_seed`` in the cell (``options``: the checked reset options)."""
        raise NotImplementedError

    def _check_options(self, options) -> dict:
        """``reset`` options as a dict, or ValueError naming what is wrong."""
        name = type(self).__name__
        if options is None:
            return {}
        if not isinstance(options, Mapping):
            raise ValueError(f"options must be a dict or None, got a {type(options).__name__}")
        unknown = sorted(repr(k) for k in options if k not in self.reset_options)
        if unknown:
            takes = ", ".join(repr(k) for k in self.reset_options) or "none"
            raise ValueError(f"{name}.reset: unknown option(s) {', '.join(unknown)}; it takes: {takes}")
        opts = dict(options)
        obj = opts.get("object")
        if obj is not None:
            if not isinstance(obj, str):
                raise ValueError(f"options['object'] must be an object name (str), got {obj!r}")
            if obj not in self.builder.catalogue:
                from sbgrasp.catalogue import UnknownObjectError

                raise ValueError(f"options['object']: {UnknownObjectError(obj, self.builder.catalogue.names())}")
        if "pose_index" in opts:
            opts["pose_index"] = _check_index(opts["pose_index"], "options['pose_index']")
        return opts

    def step(self, action: ActType) -> tuple[ObsType, float, bool, bool, dict]:
        self._require_open("step")
        if self._scene is None:
            raise RuntimeError("call reset() before step()")
        if self._episode_over:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset() before step()")
        grasp = grasp_from_action(action)  # raises GraspFormatError before touching the simulation
        T_world_cam = self._last_frame_T if self.action_frame == "camera" else np.eye(4)
        grasp_world = grasp.transformed(T_world_cam)
        self._last_grasp_world = grasp_world
        # planned once (IK with the attempt's own stream) and executed as planned
        plan = self.grasp_cell.plan(grasp_world, self.grasp_cell.scene_target(grasp.object_id))
        report = self.grasp_cell.execute(plan)
        terminated, truncated = self.episode_end()
        self._episode_over = terminated or truncated
        obs = self._observe()
        info = self._info(outcome=report.outcome, lifted=report.lifted_name, result=report.result,
                          fallen=report.fallen, disturbance=report.disturbance)
        return obs, float(report.result.success), terminated, truncated, info

    def episode_end(self) -> tuple[bool, bool]:
        """(terminated, truncated) for the scene as it is now and the attempts executed (see the
        class docstring's "Episode End")."""
        self._require_scene("episode_end")
        cleared = len(self._scene.objects) == 0
        out_of_attempts = self.attempts >= self.max_attempts
        if self.budget_is_terminal:
            return cleared or out_of_attempts, False
        return cleared, (not cleared) and out_of_attempts

    def render(self) -> np.ndarray | None:
        """``render_mode="rgb_array"``: a uint8 (360, 480, 3) third-person colour view; else None."""
        self._require_open("render")
        if self.render_mode != "rgb_array":
            return None
        if self._viewer is None:
            self._viewer = Camera(self.cell.world, viewer_camera_config(self.cell_config))
        return self._viewer.render(np.random.default_rng(0)).rgb

    def close(self) -> None:
        """Release the PyBullet clients. Idempotent; any later call but ``close`` raises RuntimeError."""
        if self._closed:
            return
        self._closed = True
        core, self.grasp_cell = self.grasp_cell, None
        self._viewer = None
        if core is not None:
            core.close()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def _require_open(self, what: str) -> None:
        if self._closed:
            raise RuntimeError(f"{type(self).__name__}.{what}() called after close(); make a new environment")

    def _require_scene(self, what: str) -> None:
        self._require_open(what)
        if self._scene is None:
            raise RuntimeError(f"call reset() before {what}()")

    # ------------------------------------------------------------------ helpers for harnesses
    @property
    def scene(self):
        return self._scene

    def privileged_objects(self) -> list:
        """Ground truth of the objects on the table (for privileged detectors such as the oracle)."""
        self._require_scene("privileged_objects")
        return self.grasp_cell.privileged_objects()

    def to_world(self, action) -> Grasp:
        """The grasp of an action, in the world frame (GraspFormatError as ``step``)."""
        self._require_scene("to_world")
        grasp = grasp_from_action(action)
        return grasp.transformed(self._last_frame_T) if self.action_frame == "camera" else grasp

    def is_reachable(self, action) -> bool:
        """Whether the arm has IK solutions for the action's pre-grasp, approach and grasp."""
        self._require_scene("is_reachable")
        return self.grasp_cell.plan(self.to_world(action), ik_seed=REACHABILITY_IK_SEED).reachable

    def probe(self) -> "SceneProbe":
        """PRIVILEGED: the scene as it is now, mirrored into a second PyBullet client, where grasps
        can be tried without touching this environment (:mod:`sbgrasp.sim.rehearsal`). Valid until
        the next ``probe()``; actions are read in this env's action frame and the last observation's
        camera pose; each try uses the IK random stream the next ``step`` will use."""
        self._require_scene("probe")
        mirrored = self.grasp_cell.probe()
        T = self._last_frame_T if self.action_frame == "camera" else np.eye(4)
        return SceneProbe(mirrored, T, owner=self)

    def nearest_object(self, action, max_distance_m: float | None = None) -> str | None:
        """Name of the object whose visible surface is nearest the grasp point (None if none within
        ``max_distance_m``; default the cell config's ``target_match_distance_m``, 0.05 m)."""
        self._require_scene("nearest_object")
        return self.grasp_cell.nearest_object(self.to_world(action).translation, max_distance_m)

    def workspace_box(self) -> tuple[tuple, tuple]:
        """(min, max) world-frame corners of the box where scene objects can be (metres)."""
        self._require_open("workspace_box")
        return self.grasp_cell.workspace_box()

    def observe(self) -> ObsType:
        """A new observation of the scene as it is (a fresh noise draw), without acting."""
        self._require_scene("observe")
        return self._observe()

    @property
    def last_render_s(self) -> float:
        """Wall-clock seconds the last observation took to render."""
        frame = getattr(self, "_last_frame", None)
        return float(frame.render_time_s) if frame is not None else 0.0

    @property
    def renderer(self) -> str:
        """What renders the observations: "egl" or "tiny" (TinyRenderer; see the class docstring)."""
        self._require_open("renderer")
        return self.cell.camera.renderer

    def _observe(self) -> ObsType:
        self._require_open("observe")
        return self.observation(self.grasp_cell.observe())

    def observation(self, frame) -> ObsType:
        """The observation dict (this env's keys and dtypes) of a camera frame of its cell."""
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

    def _info(self, outcome, lifted=None, result=None, fallen=None, disturbance=()) -> dict:
        """The info dict: the same keys (:data:`INFO_KEYS`) from ``reset`` and every ``step``."""
        disturbance = [[name, round(d, 6)] for name, d in disturbance]
        info = {
            "outcome": outcome,
            "is_success": bool(result is not None and result.success),
            "lifted_object": lifted,
            "attempts": self.attempts,
            "successes": self.successes,
            "objects_placed": self.objects_placed,
            "objects_removed": len(self.removed),
            "objects_remaining": [o.name for o in self._scene.objects],
            "object_ids": {o.body_id: o.name for o in self._scene.objects},
            "scene_seed": self._seed,
            "fallen": list(fallen or []),
            "detail": result.detail if result is not None else "",
            "sim_time_s": float(result.sim_time_s) if result is not None else 0.0,
            "disturbance_m": disturbance,
            "max_disturbance_m": max((d for _, d in disturbance), default=0.0),
            "renderer": self.cell.camera.renderer,
        }
        # wall-clock timings are not part of info (it must be reproducible): see ``last_attempt``
        return info

    def config_dict(self) -> dict:
        """Every setting of the environment (cell, physics, camera, scene), for results files."""
        return {"cell": self.cell_config.to_dict(), "scene": self.scene_config.to_dict(),
                "max_attempts": self.max_attempts, "action_frame": self.action_frame}


class SceneProbe:
    """Grasps tried on a mirror of one scene state (see :meth:`GraspEnv.probe`)."""

    def __init__(self, mirrored, T_world_action, owner: GraspEnv | None = None):
        self._mirrored = mirrored
        self._T = np.asarray(T_world_action, dtype=np.float64)
        self._owner = owner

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
        if self._owner is not None and self._owner.closed:
            raise RuntimeError(f"{type(self._owner).__name__}.probe().try_action() called after close(); "
                               "make a new environment")
        grasp = grasp_from_action(action)
        target = grasp.object_id if grasp.object_id >= 0 and grasp.object_id in self._mirrored.id_map else None
        return self._mirrored.try_grasp(grasp.transformed(self._T), target=target)


class IsolatedGraspEnv(GraspEnv):
    """Grasp one object lying alone on the table (``sbgrasp/IsolatedGrasp-v0``).

    ## Description
    One object of the GSS set (or of ``objects``) rests on the table of the simulated
    Diana-7 cell in one of its stable poses, with a seeded yaw and up to 5 cm of xy jitter
    around the workspace centre, 0.5 m in front of the robot base (world frame: base at
    the origin, z up, table top at z = 0). A fixed D435-like depth camera looks down at
    it. Each ``step`` executes one grasp with the arm: move to a pre-grasp, approach,
    close the jaws, lift and hold; the grasp succeeds when the object stays between the
    pads. The attempt is simulated physics (~0.1 s to ~1.5 s of wall time).

    ## Action Space
    ``Box(11,)`` float32 ``[tx, ty, tz, ax, ay, az, cx, cy, cz, width, depth]``: the grasp
    point t (metres, within +-2 m per axis), the approach direction a (gripper x, into the
    object) and the closing direction c (gripper y), made orthonormal by Gram-Schmidt (any
    norms in [1e-6, 1e6], not parallel), the jaw opening ``width`` (metres, 0..0.10) and
    ``depth``, how far the fingertips go past t along a (metres, 0..0.04). Frame: the
    camera frame (OpenCV: x right, y down, z forward) with ``action_frame="camera"`` (the
    default; the pose is ``obs["cam_pose"]``), the world frame with ``"world"``. ``step``
    also takes a 17-float GraspNet row or a :class:`~sbgrasp.grasp.Grasp` in the same
    frame, under the same limits (:func:`grasp_from_action`); a malformed action raises
    :class:`~sbgrasp.grasp.GraspFormatError` and leaves the environment as it was.

    ## Observation Space
    ``Dict``: ``depth`` float32 (H, W), metres along the optical axis, 0 = no reading, with
    the errors of the ``noise`` model; ``intrinsics`` float32 (3, 3), pinhole K in pixels;
    ``cam_pose`` float32 (4, 4), T_world_cam in metres; ``rgb`` uint8 (H, W, 3) with
    ``with_rgb=True``; ``segmentation`` int32 (H, W), PyBullet body ids, -1 background,
    with ``with_segmentation=True``. H x W is 360 x 640 by default (``camera``).

    ## Rewards
    1.0 when the attempt lifts the object (``info["is_success"]``), else 0.0.

    ## Starting State
    ``reset(seed=s)`` builds the scene from ``s`` alone: the same seed gives the same
    object, pose and observation. ``options`` (a dict): ``"object"``, any object name of
    the catalogue (default: drawn from the pool); ``"pose_index"``, an integer >= 0 taken
    modulo the object's resting poses (default: the constructor's ``pose_index``, else
    drawn from 0..2). Unknown keys, values of the wrong type or unknown objects raise
    ValueError and keep the current episode.

    ## Episode End
    The attempt budget (``max_attempts``, default 1) is the task, so the episode
    **terminates** (``terminated=True``) when the object leaves the table (lifted, or
    knocked off) or when the last attempt is made: a one-attempt episode terminates after
    its step. ``truncated`` is always False and the registration sets no
    ``max_episode_steps``. ``step`` after the end raises RuntimeError until ``reset``.

    ## Info
    The same keys from ``reset`` and every ``step`` (:data:`INFO_KEYS`; at reset None, 0
    or empty): ``outcome`` ("success", "empty", "slipped", "collision", "unreachable",
    "wrong_object", "physics_error"; see :mod:`sbgrasp.sim.attempt`), ``is_success``
    (bool), ``lifted_object``, ``attempts``, ``successes``, ``objects_placed``,
    ``objects_removed``, ``objects_remaining`` (names), ``object_ids`` ({body id: name}),
    ``scene_seed``, ``fallen`` (names pushed off the table by this step), ``detail``,
    ``sim_time_s`` (simulated seconds), ``disturbance_m`` ([name, metres] each object not
    lifted moved), ``max_disturbance_m`` and ``renderer`` ("egl" or "tiny").

    ## Renderer and vector environments
    Observations render with PyBullet's EGL plugin when it loads, else with TinyRenderer
    (the same image geometry; ``info["renderer"]`` says which). EGL's state is process-wide,
    so only one live environment per process gets it: in a ``SyncVectorEnv`` the first
    sub-environment renders with EGL and the others with TinyRenderer. For one renderer
    everywhere pass ``camera={"renderer": "tiny"}`` (a CameraConfig field), or use
    ``AsyncVectorEnv`` (one process, hence EGL, per sub-environment).

    ## Arguments
    ``objects``: names to draw from (default: the catalogue's GSS objects); ``pose_index``:
    the resting pose (>= 0; default drawn per reset); ``noise``: depth noise model,
    "d435" (the camera's default), "kinect", "dexnet" or "none"; ``camera``: a
    :class:`~sbgrasp.sim.camera.CameraConfig` or its dict; ``cell_config``: a
    :class:`~sbgrasp.sim.cell.CellConfig` or its dict; ``max_attempts`` (default 1);
    ``with_rgb``, ``with_segmentation`` (default False); ``action_frame``: "camera"
    (default) or "world"; ``render_mode``: None or "rgb_array" (``render()`` returns a
    360 x 480 colour view of the cell); ``catalogue``: the object catalogue (default: the
    shipped and user libraries). ``num_objects`` and ``layout`` are refused (ValueError):
    they are :class:`ClutterGraspEnv` arguments.

    ## Version History
    * v0: initial version.
    """

    scene_kind = "isolated"
    reset_options = ("object", "pose_index")
    budget_is_terminal = True

    def _check_scene_arguments(self, *, num_objects, layout, pose_index) -> None:
        for arg, value in (("num_objects", num_objects), ("layout", layout)):
            if value is not None:
                raise ValueError(f"{type(self).__name__} places one object: {arg}={value!r} is a ClutterGraspEnv "
                                 "argument")

    def _default_pool(self, catalogue) -> list[str]:
        """The catalogue's GSS objects of the pool splits."""
        return catalogue.names(scale_class="GSS", split=POOL_SPLITS)

    def _accept_pool(self, pool: list[str]) -> None:
        self._pool = sorted(pool)  # resets draw from it by index

    def _reset_scene(self, scene_seed: int, options: dict) -> None:
        """The object (``options["object"]``, else drawn) alone in resting pose ``options["pose_index"]``
        (else the constructor's, else drawn from 0..2); the draws come from ``default_rng([scene_seed, 1])``."""
        rng = np.random.default_rng([scene_seed, 1])
        name = options.get("object") or self._pool[int(rng.integers(len(self._pool)))]
        pose_index = options.get("pose_index", self.pose_index)
        if pose_index is None:
            pose_index = int(rng.integers(0, 3))
        self.grasp_cell.reset_isolated(name, pose_index, scene_seed)


class ClutterGraspEnv(GraspEnv):
    """Clear a pile of objects from the table, one grasp per step (``sbgrasp/ClutterGrasp-v0``).

    ## Description
    5-6 objects (``num_objects``) drawn from the canonical GSS and GDS objects (or from
    ``objects``) are dropped as a pile into a temporary 30 cm box that is then removed
    (``layout="pile"``), or stand upright side by side (``"packed"``), around the workspace
    centre 0.5 m in front of the robot base (world frame: base at the origin, z up, table
    top at z = 0). A fixed D435-like depth camera looks down at them. Each ``step``
    executes one grasp with the arm; a lifted object goes to the bin and leaves the
    scene, as does any object pushed off the table.

    ## Action Space
    As :class:`IsolatedGraspEnv`: ``Box(11,)`` float32 ``[tx, ty, tz, ax, ay, az, cx, cy,
    cz, width, depth]`` (metres; approach = gripper x, closing = gripper y, Gram-Schmidt;
    width 0..0.10 m, depth 0..0.04 m, |t| <= 2 m per axis), in the camera frame (OpenCV)
    by default or the world frame (``action_frame="world"``); also a 17-float GraspNet row
    or a :class:`~sbgrasp.grasp.Grasp`. A row's ``object_id`` (a body id of
    ``info["object_ids"]``) makes that object the target: lifting another one is
    "wrong_object". Malformed actions raise :class:`~sbgrasp.grasp.GraspFormatError` and
    change nothing.

    ## Observation Space
    As :class:`IsolatedGraspEnv`: ``depth`` float32 (H, W) metres, ``intrinsics`` float32
    (3, 3) pixels, ``cam_pose`` float32 (4, 4) T_world_cam metres, optional ``rgb`` uint8
    (H, W, 3) and ``segmentation`` int32 (H, W) body ids.

    ## Rewards
    1.0 for each step that lifts an object (``info["is_success"]``), else 0.0.

    ## Starting State
    ``reset(seed=s)`` builds the scene from ``s`` alone (same seed, same objects, poses and
    observation). No ``options`` are taken: any key raises ValueError.

    ## Episode End
    **Terminated** when the table is clear (every object lifted or fallen off).
    **Truncated** after ``max_attempts`` attempts (default 8) with objects left: a limit,
    not a task outcome. The registration's ``max_episode_steps`` is 8 to match; with
    ``gym.make(..., max_attempts=k)`` pass ``max_episode_steps=k`` too (or -1), or
    gymnasium's TimeLimit cuts the episode at 8. ``step`` after the end raises RuntimeError
    until ``reset``.

    ## Info
    The same keys as :class:`IsolatedGraspEnv` from ``reset`` and every ``step``.

    ## Renderer and vector environments
    As :class:`IsolatedGraspEnv`: ``info["renderer"]`` is "egl" or "tiny"; in a
    ``SyncVectorEnv`` only the first sub-environment gets EGL unless ``camera={"renderer":
    "tiny"}``; ``AsyncVectorEnv`` gives each sub-environment its own process and EGL.

    ## Arguments
    ``objects``: the pool to draw from (default: the canonical GSS and GDS objects);
    ``num_objects``: an integer or (min, max), default (5, 6); ``layout``: "pile"
    (default) or "packed"; ``max_attempts`` (default 8); ``noise``, ``camera``,
    ``cell_config``, ``with_rgb``, ``with_segmentation``, ``action_frame``,
    ``render_mode`` and ``catalogue`` as :class:`IsolatedGraspEnv`. ``pose_index`` is
    refused (ValueError): it is an :class:`IsolatedGraspEnv` argument.

    ## Version History
    * v0: initial version.
    """

    scene_kind = "clutter"

    def _check_scene_arguments(self, *, num_objects, layout, pose_index) -> None:
        if pose_index is not None:
            raise ValueError(f"{type(self).__name__} drops objects in random poses: pose_index is an "
                             "IsolatedGraspEnv argument")

    def _default_pool(self, catalogue) -> list[str]:
        """The canonical GSS and GDS objects (:func:`~sbgrasp.sim.scenes.default_clutter_pool`)."""
        return default_clutter_pool(catalogue)

    def _accept_pool(self, pool: list[str]) -> None:
        """ValueError when the pool has fewer objects than ``num_objects`` may place."""
        if self.scene_config.num_objects[1] > len(pool):
            raise ValueError(f"num_objects {self.scene_config.num_objects} needs more objects than the "
                             f"pool's {len(pool)}")

    def _reset_scene(self, scene_seed: int, options: dict) -> None:
        """A clutter scene from ``scene_seed`` and the env's scene config (no options)."""
        self.grasp_cell.reset_clutter(scene_seed, self.scene_config)

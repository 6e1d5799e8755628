"""The detector protocol: observation in, N x 17 GraspNet grasps (camera frame) out."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from sbgrasp.core.camera import CameraIntrinsics
from sbgrasp.core.privileged import PrivilegedObject  # defined in core (the cell core makes them); re-exported
from sbgrasp.core.transform import transform_points
from sbgrasp.core.workspace import DEFAULT_WORKSPACE


@dataclass
class DetectorInput:
    """What a detector sees for one attempt.

    depth_m: HxW float32 depth (m, 0 = hole); intrinsics: 3x3 K; T_world_cam: camera pose
    (OpenCV frame); rgb / segmentation: optional images; workspace_min_m / workspace_max_m:
    the world-frame box where objects can be (table top at workspace_min_m[2]; default the
    cell's, :data:`sbgrasp.core.workspace.DEFAULT_WORKSPACE`; the trial runner passes the env's);
    privileged: ground-truth objects, filled only for detectors with ``privileged = True``;
    probe: for privileged detectors that also set ``rehearses = True``, a
    :class:`sbgrasp.envs.grasp_env.SceneProbe` whose ``try_action(row)`` executes a camera-frame
    grasp in a mirror of the current scene and returns its AttemptResult (the real scene is untouched).
    """

    depth_m: np.ndarray
    intrinsics: np.ndarray
    T_world_cam: np.ndarray
    rgb: np.ndarray | None = None
    segmentation: np.ndarray | None = None
    workspace_min_m: tuple = DEFAULT_WORKSPACE.min_m
    workspace_max_m: tuple = DEFAULT_WORKSPACE.max_m
    privileged: list[PrivilegedObject] = field(default_factory=list)
    probe: object | None = None
    trial: int = -1
    attempt: int = -1

    @classmethod
    def from_observation(cls, obs: dict, **kwargs) -> "DetectorInput":
        """From an sbgrasp gymnasium observation dict."""
        return cls(depth_m=np.asarray(obs["depth"]), intrinsics=np.asarray(obs["intrinsics"], dtype=np.float64),
                   T_world_cam=np.asarray(obs["cam_pose"], dtype=np.float64), rgb=obs.get("rgb"),
                   segmentation=obs.get("segmentation"), **kwargs)

    @property
    def camera_intrinsics(self) -> CameraIntrinsics:
        """The intrinsics as a :class:`~sbgrasp.core.camera.CameraIntrinsics` (``intrinsics`` and the depth's size)."""
        h, w = np.shape(self.depth_m)[:2]
        return CameraIntrinsics.from_K(self.intrinsics, width=w, height=h)

    def point_cloud(self, frame: str = "camera", stride: int = 1) -> np.ndarray:
        """Points (N, 3) from the valid depth pixels (every ``stride``-th row and column), in the
        camera or the world frame."""
        pts, _ = self.camera_intrinsics.deproject(self.depth_m, stride=stride)
        if frame == "world":
            pts = transform_points(self.T_world_cam, pts)
        return pts


@runtime_checkable
class Detector(Protocol):
    """Anything with ``name`` and ``detect(inp) -> (N, 17) array`` (camera frame, score-sorted).

    Set ``privileged = True`` to receive ground truth in ``inp.privileged`` (clearly marked in results).
    Optional ``warm_up()``: the imports a first ``detect`` would pay for (no simulator, no state
    another thread could see); a trial worker runs it in a thread while its environment builds.
    """

    name: str

    def detect(self, inp: DetectorInput) -> np.ndarray: ...

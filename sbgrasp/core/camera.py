"""The pinhole camera model: intrinsics, projection and depth back-projection.

Conventions
-----------
* **Camera frame: OpenCV / GraspNet** -- x right, y down, z forward along the optical axis;
  depth images hold z in that frame (metres), ``0`` = no measurement.
* **Pixels**: ``(u, v)`` = (column, row), row 0 at the top. Integer coordinates are pixel
  *centres*, so pixel ``u`` covers ``[u - 0.5, u + 0.5]`` and a camera point projects to
  ``u = fx x / z + cx``, ``v = fy y / z + cy`` (OpenCV, librealsense, GraspNet all use this).
* **Resizing** an image by ``s`` keeps the image *edges* fixed (pixel edges at -0.5 and
  W-0.5), so ``f' = s f`` and ``c' = s (c + 0.5) - 0.5``. Halving the GraspNet 1280x720
  intrinsics therefore gives cx = 325.41 (not 325.66).

This is the one implementation of :func:`project_points` and :func:`depth_to_points_cam`; the
simulator's camera, ``DetectorInput.point_cloud``, the dataset frames and the grasp pictures
use it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (see the module docstring for the pixel convention)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self):
        for name in ("width", "height"):
            value = getattr(self, name)
            if int(value) != value or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def from_K(cls, K, width: int, height: int) -> "CameraIntrinsics":
        """From a 3x3 camera matrix and the image size."""
        K = np.asarray(K, dtype=np.float64)
        return cls(width=width, height=height, fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2])

    @classmethod
    def from_vector(cls, values) -> "CameraIntrinsics":
        """From ``(fx, fy, cx, cy, width, height)`` (the dataset frames' ``intrinsics`` array)."""
        fx, fy, cx, cy, width, height = (float(x) for x in np.asarray(values, dtype=np.float64).reshape(-1)[:6])
        return cls(width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy)

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width), the numpy image shape."""
        return (self.height, self.width)

    @property
    def fov_deg(self) -> tuple[float, float]:
        """(horizontal, vertical) full field of view in degrees (centred-principal-point approximation)."""
        return (
            math.degrees(2.0 * math.atan(self.width / (2.0 * self.fx))),
            math.degrees(2.0 * math.atan(self.height / (2.0 * self.fy))),
        )

    def resized(self, width: int, height: int) -> "CameraIntrinsics":
        """Intrinsics of the same camera resampled to ``width x height``.

        Image edges stay fixed: ``fx' = fx sx``, ``cx' = sx (cx + 0.5) - 0.5``
        with ``sx = width / self.width`` (same for y).
        """
        sx = width / self.width
        sy = height / self.height
        return CameraIntrinsics(
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=sx * (self.cx + 0.5) - 0.5,
            cy=sy * (self.cy + 0.5) - 0.5,
        )

    def scaled(self, factor: float) -> "CameraIntrinsics":
        """:meth:`resized` by ``factor``; the scaled size must be whole pixels."""
        w, h = self.width * factor, self.height * factor
        if abs(w - round(w)) > 1e-9 or abs(h - round(h)) > 1e-9:
            raise ValueError(f"{self.width}x{self.height} * {factor} is not a whole number of pixels")
        return self.resized(int(round(w)), int(round(h)))

    def project(self, points_cam: np.ndarray, min_z_m: float | None = None) -> np.ndarray:
        """:func:`project_points` with these intrinsics."""
        return project_points(points_cam, self, min_z_m=min_z_m)

    def deproject(self, depth_m: np.ndarray, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """:func:`depth_to_points_cam` with these intrinsics."""
        return depth_to_points_cam(depth_m, self, stride=stride)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "CameraIntrinsics":
        return cls(**data)

    @classmethod
    def d435_1280x720(cls) -> "CameraIntrinsics":
        """GraspNet-1Billion RealSense D435 intrinsics at 1280x720."""
        return cls(width=1280, height=720, fx=927.17, fy=927.37, cx=651.32, cy=349.62)

    @classmethod
    def d435_640x360(cls) -> "CameraIntrinsics":
        """The harness default: :meth:`d435_1280x720` halved (fx 463.585, cx 325.41, cy 174.56)."""
        return cls.d435_1280x720().scaled(0.5)


def d435_1280x720() -> CameraIntrinsics:
    """GraspNet-1Billion RealSense D435 intrinsics at 1280x720."""
    return CameraIntrinsics.d435_1280x720()


def d435_640x360() -> CameraIntrinsics:
    """The harness default intrinsics: :func:`d435_1280x720` halved."""
    return CameraIntrinsics.d435_640x360()


def project_points(points_cam: np.ndarray, intrinsics: CameraIntrinsics, min_z_m: float | None = None) -> np.ndarray:
    """Camera-frame points (..., 3) -> continuous pixel coordinates (..., 2) as (u, v).

    A flat input is read as (N, 3) rows. ``min_z_m``: clamp z from below before dividing (for
    drawing segments that reach behind the camera); None divides by z as it is.
    """
    p = np.asarray(points_cam, dtype=np.float64)
    if p.ndim < 2:
        p = p.reshape(-1, 3)
    if p.shape[-1] != 3:
        raise ValueError(f"points must have 3 coordinates in their last axis, got shape {p.shape}")
    z = p[..., 2] if min_z_m is None else np.maximum(p[..., 2], min_z_m)
    return np.stack((intrinsics.fx * p[..., 0] / z + intrinsics.cx, intrinsics.fy * p[..., 1] / z + intrinsics.cy),
                    axis=-1)


def depth_to_points_cam(depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                        stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Back-project valid pixels: ``(points (N, 3) camera frame [m] float64, pixels (N, 2) int as (u, v))``.

    Invalid pixels (0, negative, non-finite) are dropped; order is row-major. ``stride``: every
    ``stride``-th row and column only (pixels keep their full-image coordinates).
    """
    d = np.asarray(depth_m)
    if d.shape != intrinsics.shape:
        raise ValueError(f"depth shape {d.shape} != intrinsics shape {intrinsics.shape}")
    stride = int(stride)
    if stride < 1:
        raise ValueError(f"stride must be a positive integer, got {stride}")
    if stride > 1:
        d = d[::stride, ::stride]
    v, u = np.nonzero(np.isfinite(d) & (d > 0))
    z = d[v, u].astype(np.float64)
    if stride > 1:
        u, v = u * stride, v * stride
    pts = np.stack(((u - intrinsics.cx) * z / intrinsics.fx, (v - intrinsics.cy) * z / intrinsics.fy, z), axis=1)
    return pts, np.stack((u, v), axis=1)

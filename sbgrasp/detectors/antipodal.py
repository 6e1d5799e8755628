"""``antipodal``: a classical, non-learned grasp sampler on the observed depth cloud.

Crops the cloud to the workspace, removes the table, estimates normals (Open3D,
oriented toward the camera) and runs :func:`sbgrasp.detectors.sampler.sample_grasps`.
It only sees what the camera sees (one view, noisy depth).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sbgrasp.detectors.base import DetectorInput
from sbgrasp.detectors.sampler import SamplerConfig, sample_grasps
from sbgrasp.grasp import transform_grasp_array


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point (the first) per voxel of size ``voxel_m``; order-stable."""
    if len(points) == 0:
        return points
    keys = np.floor(points / voxel_m).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


def estimate_normals(points: np.ndarray, viewpoint: np.ndarray, radius_m: float = 0.012, max_nn: int = 30) -> np.ndarray:
    """Unit normals (Open3D hybrid KD search), flipped to face ``viewpoint``."""
    from sbgrasp.core.open3d_import import load_open3d

    o3d = load_open3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=max_nn))
    n = np.asarray(pcd.normals)
    flip = np.einsum("ij,ij->i", n, viewpoint[None] - points) < 0
    n[flip] *= -1
    return n


@dataclass
class AntipodalDetector:
    """Geometric antipodal sampler on the depth cloud (no learning, no ground truth)."""

    name: str = "antipodal"
    voxel_m: float = 0.003
    table_margin_m: float = 0.004
    seed: int = 0
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    privileged: bool = False

    def warm_up(self) -> None:
        """Import Open3D (the normals' KD search), about 0.4 s a first ``detect`` would pay."""
        from sbgrasp.core.open3d_import import load_open3d

        load_open3d()

    def detect(self, inp: DetectorInput) -> np.ndarray:
        pts = inp.point_cloud("world")
        lo = np.asarray(inp.workspace_min_m)
        hi = np.asarray(inp.workspace_max_m)
        table_z = float(lo[2])
        keep = np.all((pts >= lo) & (pts <= hi), axis=1) & (pts[:, 2] > table_z + self.table_margin_m)
        pts = voxel_downsample(pts[keep], self.voxel_m)
        if len(pts) < 10:
            return np.zeros((0, 17))
        normals = estimate_normals(pts, inp.T_world_cam[:3, 3])
        rng = np.random.default_rng([self.seed, max(inp.trial, 0), max(inp.attempt, 0)])
        grasps_world = sample_grasps(pts, normals, table_z, rng, self.sampler)
        return transform_grasp_array(grasps_world, np.linalg.inv(inp.T_world_cam))

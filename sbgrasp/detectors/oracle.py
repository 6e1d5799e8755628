"""``oracle``: a PRIVILEGED detector that reads the simulator's ground-truth meshes and poses.

It samples the complete object surfaces (occluded sides included, exact normals,
no sensor noise) and runs the same geometric sampler as ``antipodal``, keeping
only force-closure pairs. It measures what the harness allows a detector to
reach; its numbers are an upper reference, never a detector result.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from sbgrasp.detectors.base import DetectorInput
from sbgrasp.detectors.sampler import SamplerConfig, sample_grasps
from sbgrasp.grasp import transform_grasp_array


@lru_cache(maxsize=256)
def _surface_samples(mesh_path: str, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Evenly spread surface points and their face normals in the object frame (cached per mesh)."""
    import trimesh

    mesh = trimesh.load(mesh_path, force="mesh", process=False)
    n = int(np.clip(mesh.area / (spacing_m**2), 200, 6000))
    pts, faces = trimesh.sample.sample_surface(mesh, n, seed=0)
    return np.asarray(pts), np.asarray(mesh.face_normals[faces])


@dataclass
class OracleDetector:
    """Ground-truth-geometry grasp sampler (privileged: marked as such in every result)."""

    name: str = "oracle"
    spacing_m: float = 0.003
    seed: int = 0
    sampler: SamplerConfig = field(default_factory=lambda: SamplerConfig(num_seeds=80, max_collision_points=0, min_quality=0.9, unseen_contact_quality=0.0))
    privileged: bool = True

    def detect(self, inp: DetectorInput) -> np.ndarray:
        if not inp.privileged:
            raise ValueError("the oracle detector needs ground truth (DetectorInput.privileged is empty)")
        pts, nrm, ids = [], [], []
        for obj in inp.privileged:
            p, n = _surface_samples(obj.mesh_path, self.spacing_m)
            R, t = obj.T_world_obj[:3, :3], obj.T_world_obj[:3, 3]
            pts.append(p @ R.T + t)
            nrm.append(n @ R.T)
            ids.append(np.full(len(p), obj.body_id))
        points, normals, obj_ids = np.concatenate(pts), np.concatenate(nrm), np.concatenate(ids)
        table_z = float(inp.workspace_min_m[2])
        above = points[:, 2] > table_z + 0.001
        rng = np.random.default_rng([self.seed, max(inp.trial, 0), max(inp.attempt, 0)])
        grasps_world = sample_grasps(points, normals, table_z, rng, self.sampler, seed_mask=above, object_ids=obj_ids)
        return transform_grasp_array(grasps_world, np.linalg.inv(inp.T_world_cam))

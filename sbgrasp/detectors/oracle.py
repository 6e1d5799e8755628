"""``oracle``: a PRIVILEGED detector that reads the simulator's ground-truth meshes and poses.

It samples the complete object surfaces (occluded sides included, exact normals,
no sensor noise) and runs the same geometric sampler as ``antipodal``, keeping
only force-closure pairs. Then, knowing everything, it checks what the sampler's
local test cannot see: the whole hand (pads, palm, housing, adapter and wrist)
swept along the approach from the pre-grasp, against every object's surface
(:func:`hand_sweep_hits`), and it prefers grasps near the held object's centre
of mass, weighting the offset by the object's mass (the torque the pads must
resist). It measures what the harness allows a geometric detector to reach;
its numbers are an upper reference, never a detector result.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np

from sbgrasp.robot import diana7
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


@lru_cache(maxsize=256)
def _centre_of_mass(mesh_path: str) -> np.ndarray:
    """Centre of mass of the mesh at uniform density (object frame, metres)."""
    import trimesh

    mesh = trimesh.load(mesh_path, force="mesh", process=False)
    return np.asarray(mesh.center_mass if mesh.is_volume else mesh.centroid, dtype=np.float64)


@dataclass(frozen=True)
class HandModel:
    """The hand as boxes in the grasp frame (x = approach, fingertips at x = depth; metres), from
    :mod:`sbgrasp.robot.diana7`: pads, palm plate, housing, adapter disc (as a box) and a wrist
    cylinder of ``wrist_length_m`` behind the flange."""

    pad_length_m: float = diana7.PAD_LENGTH_M
    pad_thickness_m: float = diana7.PAD_THICKNESS_M
    pad_half_height_m: float = diana7.PAD_HEIGHT_M / 2
    palm_depth_m: float = diana7.PALM_DEPTH_M
    palm_half_width_m: float = diana7.FINGER_STROKE_M + diana7.PAD_THICKNESS_M + 0.005
    palm_half_height_m: float = 0.02
    housing_half_width_m: float = 0.05
    housing_half_height_m: float = 0.025
    flange_from_tip_m: float = diana7.FINGERTIP_FROM_FLANGE_M
    wrist_radius_m: float = 0.05
    wrist_length_m: float = 0.12
    margin_m: float = 0.003


def hand_sweep_hits(points_world: np.ndarray, row_world: np.ndarray, sweep_m: float,
                    hand: HandModel = HandModel(), others: np.ndarray | None = None) -> int:
    """Points of ``points_world`` (P, 3) that the hand of grasp ``row_world`` (17 floats, world frame)
    passes through on its straight approach from ``sweep_m`` back to the grasp (the pads at the
    row's opening). Points between the pads (the slab the jaws close on) are not hits, except
    those of ``others`` (a (P,) mask: points of objects other than the one to grasp), which the
    jaws would close on too (a neighbour lifted with the target, or dragged off the table)."""
    R = row_world[4:13].reshape(3, 3)
    t = row_world[13:16]
    width, depth = float(row_world[1]), float(row_world[3])
    q = (points_world - t) @ R  # grasp-frame coordinates
    x, y, z = q[:, 0], q[:, 1], q[:, 2]
    m = hand.margin_m
    ay, az = np.abs(y), np.abs(z)
    pad_x0 = depth - hand.pad_length_m
    fingers = ((x > pad_x0 - sweep_m) & (x < depth + m) & (ay > width / 2 - 1e-4)
               & (ay < width / 2 + hand.pad_thickness_m + m) & (az < hand.pad_half_height_m + m))
    palm_x0 = pad_x0 - hand.palm_depth_m
    palm = ((x > palm_x0 - sweep_m) & (x < pad_x0 + m) & (ay < hand.palm_half_width_m + m)
            & (az < hand.palm_half_height_m + m))
    flange_x = depth - hand.flange_from_tip_m
    housing = ((x > flange_x - sweep_m) & (x < palm_x0 + m) & (ay < hand.housing_half_width_m + m)
               & (az < hand.housing_half_height_m + m))
    wrist = ((x > flange_x - hand.wrist_length_m - sweep_m) & (x < flange_x + m)
             & (y * y + z * z < (hand.wrist_radius_m + m) ** 2))
    hits = fingers | palm | housing | wrist
    if others is not None:
        hits |= (others & (x > pad_x0) & (x < depth + m) & (ay <= width / 2 - 1e-4)
                 & (az < hand.pad_half_height_m + m))
    return int(hits.sum())


# exact geometry: a slab may use the whole stroke down to a 4 mm margin (a 95 mm box in the 100 mm
# jaws), and the fingertips may end just above the table (1.5 mm) with 1 mm of pad past the grasp
# point: a 3 mm key lying flat (pads touching the table lightly are no collision in the cell)
ORACLE_SAMPLER = SamplerConfig(num_seeds=80, max_collision_points=0, min_quality=0.9, unseen_contact_quality=0.0,
                               min_width_margin_m=0.004, min_depth_m=0.001)
# where that finds no grasp (a pitcher on its side: its rim and handle are ~1 % of its surface):
# five times the seeds and the antipodal sampler's quality bar
ORACLE_RETRY_SAMPLER = replace(ORACLE_SAMPLER, num_seeds=400, min_quality=0.8)


@dataclass
class OracleDetector:
    """Ground-truth-geometry grasp sampler (privileged: marked as such in every result).

    collision_aware: drop grasps whose hand sweep (:func:`hand_sweep_hits`, from ``sweep_m`` back)
    touches any object surface point; retry_sampler: a second pass where ``sampler`` leaves no
    grasp (None: none); torque_scale_kg_m: a grasp's score is divided by
    ``1 + mass x (horizontal offset of the grasp centre from the object's centre of mass) / scale``.
    """

    name: str = "oracle"
    spacing_m: float = 0.003
    seed: int = 0
    sampler: SamplerConfig = field(default_factory=lambda: ORACLE_SAMPLER)
    retry_sampler: SamplerConfig | None = field(default_factory=lambda: ORACLE_RETRY_SAMPLER)
    collision_aware: bool = True
    sweep_m: float = 0.10
    torque_scale_kg_m: float = 0.03
    privileged: bool = True

    def detect(self, inp: DetectorInput) -> np.ndarray:
        if not inp.privileged:
            raise ValueError("the oracle detector needs ground truth (DetectorInput.privileged is empty)")
        pts, nrm, ids = [], [], []
        com, mass = {}, {}
        for obj in inp.privileged:
            p, n = _surface_samples(obj.mesh_path, self.spacing_m)
            R, t = obj.T_world_obj[:3, :3], obj.T_world_obj[:3, 3]
            pts.append(p @ R.T + t)
            nrm.append(n @ R.T)
            ids.append(np.full(len(p), obj.body_id))
            com[obj.body_id] = R @ _centre_of_mass(obj.mesh_path) + t
            mass[obj.body_id] = float(obj.mass_kg)
        points, normals, obj_ids = np.concatenate(pts), np.concatenate(nrm), np.concatenate(ids)
        table_z = float(inp.workspace_min_m[2])
        above = points[:, 2] > table_z + 0.001
        rng = np.random.default_rng([self.seed, max(inp.trial, 0), max(inp.attempt, 0)])
        def candidates(cfg: SamplerConfig) -> np.ndarray:
            g = sample_grasps(points, normals, table_z, rng, cfg, seed_mask=above, object_ids=obj_ids)
            return self.rerank(g, points, com, mass, obj_ids) if len(g) else g

        grasps_world = candidates(self.sampler)
        if not len(grasps_world) and self.retry_sampler is not None:
            grasps_world = candidates(self.retry_sampler)
        return transform_grasp_array(grasps_world, np.linalg.inv(inp.T_world_cam))

    def rerank(self, grasps_world: np.ndarray, points: np.ndarray, com: dict, mass: dict,
               obj_ids: np.ndarray | None = None) -> np.ndarray:
        """Drop colliding hand sweeps (a neighbour between the pads included: ``obj_ids`` (P,) are
        the points' bodies), weight scores by the torque about the centre of mass, re-sort."""
        keep = np.ones(len(grasps_world), dtype=bool)
        out = grasps_world.copy()
        for i, row in enumerate(out):
            body = int(row[16])
            others = None if obj_ids is None else obj_ids != body
            if self.collision_aware and hand_sweep_hits(points, row, self.sweep_m, others=others) > 0:
                keep[i] = False
                continue
            if body in com and self.torque_scale_kg_m > 0:
                offset = np.linalg.norm((row[13:16] - com[body])[:2])
                out[i, 0] = row[0] / (1.0 + mass[body] * offset / self.torque_scale_kg_m)
        out = out[keep]
        return out[np.argsort(-out[:, 0], kind="stable")]

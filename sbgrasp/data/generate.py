"""Generate a GraspNet-style dataset: object labels, clutter scenes, rendered frames, scene labels.

Pipeline (``generate_dataset``), all deterministic from ``DatasetConfig.seed``:

1. pick the objects of each split (the catalogue's ``split`` field: seen / similar / novel);
2. label every object (:mod:`sbgrasp.data.annotate`; cached by content hash) and copy the
   label files into ``DIR/objects``;
3. for every planned scene (``train`` from seen objects, ``test_seen`` / ``test_similar`` /
   ``test_novel`` from their split's objects): drop a clutter pile
   (:class:`sbgrasp.sim.scenes.SceneBuilder`), record the mesh-frame object poses, compute
   the scene collision labels (every labelled grasp of every object against the other
   objects and the table), then render ``views`` frames from seeded camera poses on a
   spherical cap around the workspace: clean depth, noisy depth (``d435`` by default),
   segmentation, intrinsics, camera pose, object poses, and the clean cloud for
   Noisy-clean Mix (mesh surface points at 5 mm voxels plus a synthetic table, kept only
   within 8 mm of the real noisy cloud so occluded parts stay missing);
4. write ``done.json`` per scene (resume skips finished scenes) and the manifest.

The layout on disk is described in :mod:`sbgrasp.data.layout`. The simulator is only
reached through :mod:`sbgrasp.sim` (Cell, SceneBuilder, Camera).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sbgrasp.data import layout
from sbgrasp.data.annotate import (
    ANNOTATION_VERSION, AnnotationConfig, ObjectLabels, annotate_library, file_sha256, grasp_rotations,
)
from sbgrasp.assets.meshes import load_mesh
from sbgrasp.geometry.collision import (
    DEFAULT_GRIPPER, GripperGeometry, mesh_collisions, plane_collisions, surface_points,
)
from sbgrasp.geometry.force_closure import MeshRaycaster

FORMAT = "sbgrasp-graspnet-dataset"
FORMAT_VERSION = 1


# ----------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class ViewConfig:
    """Camera poses of a scene: ``workspace_camera_pose`` with seeded distance / tilt / azimuth.

    Azimuths are evenly spread over ``azimuth_deg`` (with a seeded offset per scene);
    azimuth 0 looks from the far side of the table (+x) back towards the robot base,
    so the parked arm stays out of view. ``target_jitter_m``: look-at point offset.
    """

    distance_m: tuple = (0.50, 0.70)
    tilt_deg: tuple = (10.0, 45.0)
    azimuth_deg: tuple = (-120.0, 120.0)
    target_jitter_m: float = 0.03

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


@dataclass(frozen=True)
class DatasetConfig:
    """Everything that defines a generated dataset (saved in the manifest, hashed for resume).

    objects_per_split: max objects taken per object split (None = all; the first by name);
    object_names: {object split: [names]} to use instead (unknown names are refused);
    train_extra_splits: object splits whose objects join the ``seen`` objects in the training
    scenes (``("shapes_train",)``: the novel-shape training objects; their count per split is
    limited by ``objects_per_split`` too); never in a test split; train_extra_share: the share
    of training scenes (chosen by a hash of the scene seed) built from those objects only, the
    others from ``seen`` objects only, so the procedural library keeps its weight;
    scale_classes: restrict the objects (None = all); scenes: number of scenes per dataset
    split; views: frames per scene (train, test); objects_per_scene: (min, max) objects
    dropped per scene (capped by the pool); image_scale: of the 1280x720 D435 intrinsics;
    noise: depth noise model name; clean_voxel_m / clean_keep_m: NcM clean cloud voxel and
    visibility distance; table_margin_m: synthetic table extent beyond the workspace;
    scene_collisions: compute scene collision labels.
    """

    name: str = "custom"
    seed: int = 2022
    annotation: AnnotationConfig = field(default_factory=AnnotationConfig)
    objects_per_split: dict = field(default_factory=lambda: {"seen": None, "similar": None, "novel": None})
    scale_classes: tuple | None = None
    scenes: dict = field(default_factory=lambda: {"train": 40, "test_seen": 8, "test_similar": 8, "test_novel": 8})
    views: tuple = (8, 4)
    objects_per_scene: tuple = (5, 8)
    layout: str = "pile"
    pile_box_m: float = 0.30
    settle_max_s: float = 3.0
    image_scale: float = 0.5
    noise: str = "d435"
    renderer: str = "auto"
    camera: ViewConfig = field(default_factory=ViewConfig)
    clean_voxel_m: float = 0.005
    clean_keep_m: float = 0.008
    table_margin_m: float = 0.10
    scene_collisions: bool = True
    gripper: GripperGeometry = field(default_factory=GripperGeometry)
    object_names: dict | None = None
    train_extra_splits: tuple = ()
    train_extra_share: float = 0.5

    def __post_init__(self):
        for k in self.scenes:
            if k not in layout.SPLIT_NAMES:
                raise ValueError(f"unknown dataset split {k!r} in scenes; use {list(layout.SPLIT_NAMES)}")
        object.__setattr__(self, "views", tuple(int(v) for v in self.views))
        object.__setattr__(self, "objects_per_scene", tuple(int(v) for v in self.objects_per_scene))
        if self.scale_classes is not None:
            object.__setattr__(self, "scale_classes", tuple(self.scale_classes))
        object.__setattr__(self, "train_extra_splits", tuple(self.train_extra_splits))
        for s in self.train_extra_splits:
            if s in ("seen", "similar", "novel", "shapes_dev", "shapes_test"):
                raise ValueError(f"train_extra_splits may not name {s!r} (a test or dev object split)")

    def views_for(self, split: str) -> int:
        return self.views[0] if split == "train" else self.views[1]

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["annotation"] = self.annotation.to_dict()
        d["camera"] = self.camera.to_dict()
        d["views"] = list(self.views)
        d["objects_per_scene"] = list(self.objects_per_scene)
        d["scale_classes"] = list(self.scale_classes) if self.scale_classes is not None else None
        if self.object_names is None:
            d.pop("object_names")  # absent, so datasets made before the field keep their hash
        else:
            d["object_names"] = {k: list(v) for k, v in self.object_names.items()}
        if not self.train_extra_splits:
            d.pop("train_extra_splits")  # likewise
            d.pop("train_extra_share")
        else:
            d["train_extra_splits"] = list(self.train_extra_splits)
        return d

    def hash(self) -> str:
        blob = json.dumps(self.to_dict(), sort_keys=True) + ANNOTATION_VERSION + str(FORMAT_VERSION)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def replace(self, **kw) -> "DatasetConfig":
        return dataclasses.replace(self, **kw)


def dataset_physics():
    """The physics datasets settle their scenes with: fixed (dt 1/240 s, 100 solver iterations, the
    founding cell's), not the trial cell's current default, so a dataset config always yields the
    same scenes (its hash covers the config only). Changing it needs a FORMAT_VERSION bump."""
    from sbgrasp.sim.world import PhysicsConfig

    return PhysicsConfig(dt_s=1.0 / 240.0, solver_iterations=100)


def extra_scene(scene_seed_: int, share: float) -> bool:
    """Whether a training scene draws from the extra training objects (``train_extra_splits``)."""
    h = int(hashlib.sha256(f"extra:{scene_seed_}".encode()).hexdigest()[:8], 16)
    return h < share * 0x100000000


def scene_seed(seed: int, split: str, index: int) -> int:
    """Seed of one scene, independent of generation order."""
    h = hashlib.sha256(f"{seed}:{split}:{index}".encode()).hexdigest()
    return int(h[:8], 16)


# ----------------------------------------------------------------------------- objects


def select_objects(catalogue, config: DatasetConfig) -> dict[str, list]:
    """{object split: [ObjectInfo]} per the config (sorted by name, first N of each split)."""
    out = {}
    for split in ("seen", "similar", "novel") + tuple(config.train_extra_splits):
        infos = catalogue.select(scale_classes=config.scale_classes, splits=split)
        if config.object_names and split in config.object_names:
            by_name = {o.name: o for o in infos}
            missing = [n for n in config.object_names[split] if n not in by_name]
            if missing:
                raise ValueError(f"dataset {config.name!r}: no {split!r} objects named {missing} in the library")
            out[split] = [by_name[n] for n in config.object_names[split]]
            continue
        n = config.objects_per_split.get(split)
        out[split] = infos if n is None else infos[: int(n)]
    return out


def urdf_com_m(urdf_path: str | Path) -> np.ndarray:
    """Centre of mass (the URDF inertial origin) in the link frame; zeros when absent.

    PyBullet reports a body's base pose at its centre of mass, so the mesh (link)
    frame is ``T_world_base @ inv(translation(com))`` (URDFs written by sbgrasp have
    no inertial rotation).
    """
    import xml.etree.ElementTree as ET

    root = ET.parse(str(urdf_path)).getroot()
    link = root.find("link")
    if link is None:
        return np.zeros(3)
    origin = link.find("inertial/origin")
    if origin is None or "xyz" not in origin.attrib:
        return np.zeros(3)
    rpy = [float(v) for v in origin.attrib.get("rpy", "0 0 0").split()]
    if any(abs(v) > 1e-9 for v in rpy):
        raise ValueError(f"{urdf_path}: inertial frames with rotation are not supported")
    return np.array([float(v) for v in origin.attrib["xyz"].split()])


def _transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


def _inv(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


# ----------------------------------------------------------------------------- scene collisions


def scene_collision_labels(objects: list[tuple[ObjectLabels, object, np.ndarray]], table_z_m: float = 0.0,
                           geom: GripperGeometry = DEFAULT_GRIPPER, nthreads: int = 1,
                           broad_phase_voxel_m: float = 0.004) -> list[np.ndarray]:
    """Per object: (P, V, A, D) bool, the labelled grasp (opened to its collision-check width)
    hits another object of the scene or the table (half-space z < table_z_m, world frame).

    ``objects``: (labels, trimesh mesh in the object frame, T_world_obj) per scene object.
    Only valid grasps (force closure, no self-collision) are tested; the others are False.
    The table test is exact (lowest box corner). Against the other objects: a broad phase on
    their surface points (``broad_phase_voxel_m`` voxels, distances padded by that voxel)
    skips grasp points farther from them than the gripper reaches, then (point, view) pairs
    whose swept cylinder (all angles and depths, the widest valid opening) holds none of
    them; the remaining grasps get the ray probes of
    :func:`sbgrasp.geometry.collision.mesh_collisions`.
    """
    from scipy.spatial import cKDTree

    posed = [(_transform(T, np.asarray(m.vertices)), np.asarray(m.faces)) for _, m, T in objects]
    clouds = [_transform(T, surface_points(m, broad_phase_voxel_m, seed=0)) for _, m, T in objects]
    out = []
    n = len(objects)
    reach = geom.max_reach_m
    pad = broad_phase_voxel_m
    for i, (lab, _mesh, T) in enumerate(objects):
        cfg = lab.config
        shape = lab.mu_code.shape
        P, V, A, D = shape
        coll = np.zeros(shape, dtype=bool)
        valid = lab.valid
        idx = np.flatnonzero(valid)
        if len(idx) == 0:
            out.append(coll)
            continue
        R_obj = grasp_rotations(V, A).reshape(V * A, 3, 3)
        R_world = T[:3, :3][None] @ R_obj                                     # (VA, 3, 3)
        pts_world = _transform(T, lab.points)
        w_open = lab.open_width()
        depths = np.asarray(cfg.depths_m)
        pi, va, di = idx // (V * A * D), (idx // D) % (V * A), idx % D
        flat = coll.reshape(-1)
        flat[idx] = plane_collisions(R_world[va], pts_world[pi], w_open.reshape(-1)[idx], depths[di],
                                     (0.0, 0.0, 1.0), table_z_m, geom)
        others = [j for j in range(n) if j != i]
        if others:
            tree = cKDTree(np.concatenate([clouds[j] for j in others]))
            cloud = tree.data
            # (point, view) pairs that still have a valid grasp clear of the table
            open_pv = np.zeros((P, V), dtype=bool)
            left = idx[~flat[idx]]
            open_pv[left // (V * A * D), (left // (A * D)) % V] = True
            dp, _ = tree.query(pts_world, k=1, distance_upper_bound=reach + pad)
            pts_near = np.flatnonzero(np.isfinite(dp) & open_pv.any(axis=1))
            need = np.zeros((P, V), dtype=bool)
            if len(pts_near):
                x0, x1 = -(geom.depth_base_m + geom.finger_width_m), max(depths)
                approach = R_world.reshape(V, A, 3, 3)[:, 0, :, 0]             # (V, 3)
                nbrs = tree.query_ball_point(pts_world[pts_near], r=reach + pad)
                for k, p_i in enumerate(pts_near):
                    if not nbrs[k]:
                        continue
                    views = np.flatnonzero(open_pv[p_i])
                    wmax = np.where(valid[p_i, views], w_open[p_i, views], 0.0).max(axis=(1, 2))
                    radius = np.hypot(wmax / 2 + geom.finger_width_m, geom.height_m / 2) + pad
                    q = cloud[nbrs[k]] - pts_world[p_i]                         # (m, 3)
                    x = q @ approach[views].T                                   # (m, v) along the approach
                    rad2 = np.einsum("ij,ij->i", q, q)[:, None] - x * x
                    inside = (x > x0 - pad) & (x < x1 + pad) & (rad2 < radius[None, :] ** 2)
                    need[p_i, views] = inside.any(axis=0)
            check = idx[need[pi, va // A] & ~flat[idx]]
            if len(check):
                rc = MeshRaycaster([posed[j] for j in others], nthreads=nthreads)
                cpi, cva, cdi = check // (V * A * D), (check // D) % (V * A), check % D
                flat[check] = mesh_collisions(rc, R_world[cva], pts_world[cpi], w_open.reshape(-1)[check],
                                              depths[cdi], geom)
        out.append(coll)
    return out


# ----------------------------------------------------------------------------- clean clouds


def clean_cloud(surface_pts_obj: list[np.ndarray], T_cam_obj: list[np.ndarray], table_pts_world: np.ndarray,
                T_world_cam: np.ndarray, real_points_cam: np.ndarray, keep_m: float) -> tuple[np.ndarray, np.ndarray]:
    """NcM clean cloud of a frame: object surface points (labels 1..K) + synthetic table (label 0),
    camera frame, keeping only points within ``keep_m`` of the real (noisy) cloud."""
    from scipy.spatial import cKDTree

    parts, labels = [], []
    T_cam_world = _inv(T_world_cam)
    parts.append(_transform(T_cam_world, table_pts_world))
    labels.append(np.zeros(len(table_pts_world), dtype=np.uint8))
    for k, (pts, T) in enumerate(zip(surface_pts_obj, T_cam_obj)):
        parts.append(_transform(T, pts))
        labels.append(np.full(len(pts), k + 1, dtype=np.uint8))
    pts = np.concatenate(parts)
    lab = np.concatenate(labels)
    if len(real_points_cam) == 0 or len(pts) == 0:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.uint8)
    lo, hi = pts.min(axis=0) - keep_m, pts.max(axis=0) + keep_m
    real = real_points_cam[np.all((real_points_cam >= lo) & (real_points_cam <= hi), axis=1)]
    if len(real) == 0:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.uint8)
    tree = cKDTree(real)
    d, _ = tree.query(pts, k=1, distance_upper_bound=keep_m)
    keep = np.isfinite(d)
    return pts[keep].astype(np.float32), lab[keep]


def camera_poses(rng: np.random.Generator, n: int, centre, cfg: ViewConfig):
    """``n`` (position, target, up) tuples on a spherical cap around ``centre`` (seeded)."""
    from sbgrasp.sim.camera import workspace_camera_pose

    lo, hi = cfg.azimuth_deg
    span = hi - lo
    offset = rng.uniform(0, span / max(n, 1))
    out = []
    for j in range(n):
        az = lo + offset + j * span / max(n, 1)
        tilt = rng.uniform(*cfg.tilt_deg)
        dist = rng.uniform(*cfg.distance_m)
        target = np.asarray(centre, dtype=np.float64) + np.r_[rng.uniform(-1, 1, 2) * cfg.target_jitter_m, 0.0]
        out.append(workspace_camera_pose(target, dist, tilt, az))
    return out


# ----------------------------------------------------------------------------- scene worker


class SceneWorker:
    """Builds and renders scenes in one simulator cell (one per process; EGL is one-per-process)."""

    def __init__(self, config: DatasetConfig, out_dir: Path, catalogue, label_paths: dict[str, str]):
        from sbgrasp.sim.camera import CameraConfig, d435_1280x720
        from sbgrasp.sim.cell import Cell, CellConfig
        from sbgrasp.sim.scenes import SceneBuilder

        self.config = config
        self.out = Path(out_dir)
        self.catalogue = catalogue
        self.label_paths = label_paths
        cam = CameraConfig(intrinsics=d435_1280x720().scaled(config.image_scale), noise=config.noise,
                           renderer=config.renderer, with_rgb=False, with_segmentation=True)
        self.cell = Cell(CellConfig(camera=cam, physics=dataset_physics()))
        self.builder = SceneBuilder(self.cell, catalogue=catalogue)
        self._labels: dict[str, ObjectLabels] = {}
        self._meshes: dict = {}
        self._surface: dict[str, np.ndarray] = {}
        self._com: dict[str, np.ndarray] = {}
        lo, hi = self.cell.workspace_bounds()
        m = config.table_margin_m
        g = config.clean_voxel_m
        xs = np.arange(lo[0] - m, hi[0] + m + 1e-9, g)
        ys = np.arange(lo[1] - m, hi[1] + m + 1e-9, g)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        self.table_z = float(self.cell.config.workspace_centre_m[2])
        self.table_pts = np.stack([X.ravel(), Y.ravel(), np.full(X.size, self.table_z)], axis=1)

    def close(self) -> None:
        self.cell.close()

    def _object(self, name: str):
        if name not in self._labels:
            info = self.catalogue.get(name)
            lab = ObjectLabels.load(self.label_paths[name])
            lab.tolerance_mm = None  # not needed for scene labels; keeps the worker's cache smaller
            self._labels[name] = lab
            mesh = load_mesh(info.visual_mesh_path)
            self._meshes[name] = mesh
            self._surface[name] = surface_points(mesh, self.config.clean_voxel_m, seed=0)
            self._com[name] = urdf_com_m(info.urdf_path)
        return self._labels[name], self._meshes[name], self._surface[name], self._com[name]

    def generate(self, sid: str, split: str, index: int) -> dict:
        from sbgrasp.sim.scenes import SceneConfig

        cfg = self.config
        t0 = time.perf_counter()
        seed = scene_seed(cfg.seed, split, index)
        pool = tuple(sorted(self.pools[split]))
        object_split = layout.SPLIT_OBJECTS[split]
        if split == "train" and self.pools.get("train_extra") and extra_scene(seed, cfg.train_extra_share):
            pool = tuple(sorted(self.pools["train_extra"]))
            object_split = "+".join(cfg.train_extra_splits)
        lo, hi = cfg.objects_per_scene
        hi = min(hi, len(pool))
        lo = min(lo, hi)
        scfg = SceneConfig(kind="clutter", object_pool=pool, num_objects=(lo, hi), layout=cfg.layout,
                           pile_box_m=cfg.pile_box_m, settle_max_s=cfg.settle_max_s)
        scene = self.builder.build_clutter(seed, scfg)
        t_build = time.perf_counter() - t0
        world = self.cell.world
        objs = []
        for k, o in enumerate(scene.objects):
            lab, mesh, surf, com = self._object(o.name)
            T_base = world.body_pose_matrix(o.body_id)
            T_com = np.eye(4)
            T_com[:3, 3] = com
            objs.append({"name": o.name, "body_id": o.body_id, "instance": k + 1,
                         "T_world_obj": T_base @ _inv(T_com), "scale_class": o.scale_class})
        tmp = self.out / "scenes" / (sid + ".tmp")
        if tmp.exists():
            shutil.rmtree(tmp)
        (tmp / "frames").mkdir(parents=True)
        # scene collision labels
        t1 = time.perf_counter()
        coll_stats = {}
        if cfg.scene_collisions and objs:
            items = [(self._labels[o["name"]], self._meshes[o["name"]], o["T_world_obj"]) for o in objs]
            masks = scene_collision_labels(items, self.table_z, cfg.gripper)
            arrays = {}
            for o, mask, (lab, _, _) in zip(objs, masks, items):
                arrays[o["name"]] = np.packbits(mask.reshape(-1))
                arrays["shape__" + o["name"]] = np.asarray(mask.shape, dtype=np.int64)
                nv = int(lab.valid.sum())
                coll_stats[o["name"]] = {"valid": nv, "scene_collisions": int(mask.sum())}
            np.savez_compressed(tmp / "collision.npz", **arrays)
        t_coll = time.perf_counter() - t1
        # frames
        t2 = time.perf_counter()
        rng = np.random.default_rng([seed, 1])
        poses = camera_poses(rng, cfg.views_for(split), self.cell.config.workspace_centre_m, cfg.camera)
        body_to_inst = {o["body_id"]: o["instance"] for o in objs}
        cam = self.cell.camera
        views = []
        for f, (pos, target, up) in enumerate(poses):
            cam.set_pose(pos, target, up)
            frame = cam.render(np.random.default_rng([seed, 2, f]))
            seg = np.zeros(frame.segmentation.shape, dtype=np.uint8)
            for b, inst in body_to_inst.items():
                seg[frame.segmentation == b] = inst
            T_world_cam = frame.T_world_cam
            T_cam_world = _inv(T_world_cam)
            T_cam_obj = np.stack([T_cam_world @ o["T_world_obj"] for o in objs]) if objs else np.zeros((0, 4, 4))
            # noisy cloud near the workspace for the clean-cloud visibility test
            intr = frame.intrinsics
            depth = frame.depth_m
            v, u = np.nonzero(depth > 0)
            z = depth[v, u].astype(np.float64)
            real = np.stack([(u - intr.cx) * z / intr.fx, (v - intr.cy) * z / intr.fy, z], axis=1)
            surf = [self._surface[o["name"]] for o in objs]
            cpts, clab = clean_cloud(surf, list(T_cam_obj), self.table_pts, T_world_cam, real, cfg.clean_keep_m)
            np.savez_compressed(
                tmp / "frames" / f"{layout.frame_name(f)}.npz",
                depth=layout.encode_depth(frame.depth_m),
                depth_clean=layout.encode_depth(frame.depth_clean_m),
                depth_scale_m=np.float64(layout.DEPTH_SCALE_M),
                segmentation=seg,
                intrinsics=np.array([intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height], dtype=np.float64),
                T_world_cam=T_world_cam,
                T_cam_obj=T_cam_obj,
                clean_points=cpts,
                clean_labels=clab,
            )
            views.append({"frame": f, "position_m": list(map(float, pos)), "target_m": list(map(float, target)),
                          "up": list(map(float, up)), "renderer": frame.renderer})
        t_frames = time.perf_counter() - t2
        info = {
            "scene_id": sid, "split": split, "index": index, "seed": seed,
            "object_split": object_split,
            "objects": [{"name": o["name"], "instance": o["instance"], "scale_class": o["scale_class"],
                         "T_world_obj": np.asarray(o["T_world_obj"]).tolist()} for o in objs],
            "sim_manifest": scene.manifest.to_dict(),
            "views": views,
            "table_z_m": self.table_z,
            "workspace_centre_m": [float(v) for v in self.cell.config.workspace_centre_m],
            "collision_stats": coll_stats,
            "timing_s": {"build": t_build, "collisions": t_coll, "frames": t_frames,
                         "total": time.perf_counter() - t0},
        }
        (tmp / "scene.json").write_text(json.dumps(info, indent=1))
        (tmp / "done.json").write_text(json.dumps({"scene_id": sid, "config_hash": cfg.hash(),
                                                   "timing_s": info["timing_s"]}))
        final = self.out / "scenes" / sid
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        return info


# ----------------------------------------------------------------------------- driver

_WORKER: SceneWorker | None = None


def _init_worker(config_dict, out_dir, catalogue_folders, label_paths, pools):
    global _WORKER
    cfg = config_from_dict(config_dict)
    catalogue = _catalogue_from_folders(catalogue_folders)
    _WORKER = SceneWorker(cfg, Path(out_dir), catalogue, label_paths)
    _WORKER.pools = pools


def _run_scene(job):
    sid, split, index = job
    info = _WORKER.generate(sid, split, index)
    return sid, info["timing_s"]


def _catalogue_from_folders(folders):
    from sbgrasp.catalogue import Catalogue, load_catalogue, read_library

    if folders is None:
        return load_catalogue()
    objs = []
    for f in folders:
        objs += read_library(Path(f))
    return Catalogue(objs)


def config_from_dict(d: dict) -> DatasetConfig:
    d = dict(d)
    d["annotation"] = AnnotationConfig.from_dict(d["annotation"])
    cam = dict(d["camera"])
    d["camera"] = ViewConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in cam.items()})
    d["gripper"] = GripperGeometry(**d["gripper"])
    d["views"] = tuple(d["views"])
    d["objects_per_scene"] = tuple(d["objects_per_scene"])
    if d.get("scale_classes") is not None:
        d["scale_classes"] = tuple(d["scale_classes"])
    return DatasetConfig(**d)


def planned_scenes(config: DatasetConfig) -> list[tuple[str, str, int]]:
    jobs = []
    for split in layout.SPLIT_NAMES:
        for i in range(int(config.scenes.get(split, 0))):
            jobs.append((layout.scene_id(split, i), split, i))
    return jobs


def _software() -> dict:
    import trimesh

    from sbgrasp.core.open3d_import import load_open3d

    open3d = load_open3d()

    vers = {"python": sys.version.split()[0], "numpy": np.__version__, "open3d": open3d.__version__,
            "trimesh": trimesh.__version__, "platform": platform.platform()}
    try:
        from importlib.metadata import version  # the version only; pybullet is used through sbgrasp.sim

        vers["pybullet"] = version("pybullet")
    except Exception:
        pass
    try:
        from sbgrasp import __version__

        vers["sbgrasp"] = __version__
    except Exception:
        pass
    from sbgrasp.core.numerics import child_environment, numerics_report

    # what decides the scenes' floating point: this process's, and what the spawned workers that
    # compute scenes and labels get on top (always used where this process rounds unportably)
    vers["numerics"] = {**numerics_report(), "worker_env_added": child_environment()}
    return vers


def _link_or_copy(src: Path, dst: Path) -> None:
    """Hard-link the cached label file into the dataset (same file system), else copy it."""
    tmp = dst.with_name(dst.name + ".tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def generate_dataset(config: DatasetConfig, out_dir: str | Path, *, catalogue=None, catalogue_folders=None,
                     cache_dir: str | Path | None = None, workers: int = 1, progress: bool = True,
                     max_scenes: int | None = None, log=None) -> dict:
    """Generate (or resume) the dataset in ``out_dir``; returns the final manifest dict.

    ``catalogue``: objects to use (default: the shipped + user library); pass
    ``catalogue_folders`` (library folders) instead when ``workers > 1`` so the worker
    processes can rebuild it. ``max_scenes``: stop after that many new scenes (for
    timing a partial run). A folder holding a dataset of a different config is refused.
    """
    log = log or (lambda msg: print(msg, file=sys.stderr))
    out = Path(out_dir)
    t_start = time.perf_counter()
    if catalogue is None:
        catalogue = _catalogue_from_folders(catalogue_folders)
    cfg_hash = config.hash()
    mpath = out / layout.MANIFEST
    previous = None
    if mpath.is_file():
        previous = json.loads(mpath.read_text())
        if previous.get("config_hash") != cfg_hash:
            raise ValueError(f"{out} holds a dataset of another configuration "
                             f"({previous.get('config', {}).get('name')!r}, hash {previous.get('config_hash')}); "
                             "use a new --out folder")
    out.mkdir(parents=True, exist_ok=True)
    selected = select_objects(catalogue, config)
    needed_splits = {layout.SPLIT_OBJECTS[s] for s, n in config.scenes.items() if n > 0}
    for s in needed_splits:
        if not selected[s]:
            raise ValueError(f"no {s!r} objects in the library for the dataset's {s} scenes "
                             f"({len(catalogue)} objects known; build the object library first)")
    extra = tuple(config.train_extra_splits)
    for s in extra:
        if not selected[s] and config.scenes.get("train", 0) > 0:
            raise ValueError(f"no {s!r} objects in the library for the training scenes "
                             "(build them first: sbgrasp assets build-shapes --split shapes_train)")
    all_objs = [o for s in ("seen", "similar", "novel") + extra for o in selected[s]]
    # 1. object labels
    t0 = time.perf_counter()
    log(f"[data] labelling {len(all_objs)} objects ({config.annotation.grasps_per_object} grasps each)")
    res = annotate_library(all_objs, config.annotation, cache_dir=cache_dir, workers=workers, progress=progress)
    (out / "objects").mkdir(exist_ok=True)
    objects_meta = {}
    for o in all_objs:
        r = res[o.name]
        dst = out / "objects" / f"{o.name}.npz"
        src_hash = Path(r["path"]).stem.rsplit("-", 1)[-1]
        if not dst.is_file() or (previous or {}).get("objects", {}).get(o.name, {}).get("label_key") != src_hash:
            _link_or_copy(Path(r["path"]), dst)
        objects_meta[o.name] = {
            "split": o.split, "scale_class": o.scale_class, "family": o.family,
            "label_file": f"objects/{o.name}.npz", "label_key": src_hash, "cache_hit": r["hit"],
            "label_seconds": r["seconds"], "num_grasps": r["num_grasps"],
            "mesh_path": str(o.visual_mesh_path), "mesh_sha256": file_sha256(o.visual_mesh_path),
            "urdf_path": str(o.urdf_path), "com_m": urdf_com_m(o.urdf_path).tolist(),
        }
    t_labels = time.perf_counter() - t0
    jobs = planned_scenes(config)
    splits = {s: [sid for sid, sp, _ in jobs if sp == s] for s in layout.SPLIT_NAMES}
    (out / layout.SPLITS_FILE).write_text(json.dumps(splits, indent=1))
    manifest = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "config_hash": cfg_hash,
        "config": config.to_dict(), "annotation_version": ANNOTATION_VERSION,
        "seeds": {"dataset": config.seed, "scenes": {sid: scene_seed(config.seed, sp, i) for sid, sp, i in jobs}},
        "objects": objects_meta, "table_z_m": 0.0, "software": _software(),
        "created": (previous or {}).get("created", time.strftime("%Y-%m-%dT%H:%M:%S")),
        "status": "in progress", "timing_s": dict((previous or {}).get("timing_s", {})),
    }
    mpath.write_text(json.dumps(manifest, indent=1))
    # 2. scenes
    todo = [j for j in jobs if not (out / "scenes" / j[0] / "done.json").is_file()]
    skipped = len(jobs) - len(todo)
    if max_scenes is not None:
        todo = todo[: int(max_scenes)]
    log(f"[data] {len(jobs)} scenes planned, {skipped} already done, generating {len(todo)}")
    pools = {s: [o.name for o in selected[layout.SPLIT_OBJECTS[s]]] for s in layout.SPLIT_NAMES}
    if extra:
        pools["train_extra"] = [o.name for s in extra for o in selected[s]]
    label_paths = {o.name: str(out / "objects" / f"{o.name}.npz") for o in all_objs}
    t1 = time.perf_counter()
    scene_times = {}
    if todo:
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), desc="scenes", unit="scene")
        from sbgrasp.core.numerics import needs_portable_child, portable_spawn_pool

        # in this process when a worker's start (cell, EGL: seconds) would not pay, unless this
        # process rounds unportably (AVX-512 NumPy): then in workers that do not (core.numerics)
        if (workers <= 1 or len(todo) < 4 * workers) and not needs_portable_child():
            worker = SceneWorker(config, out, catalogue, label_paths)
            worker.pools = pools
            try:
                for sid, split, i in todo:
                    scene_times[sid] = worker.generate(sid, split, i)["timing_s"]
                    if bar is not None:
                        bar.update(1)
            finally:
                worker.close()
        else:
            folders = catalogue_folders
            if folders is None:  # the library folders of the objects actually used
                folders = sorted({str(Path(o.urdf_path).parent.parent) for o in all_objs})
            with portable_spawn_pool(min(workers, len(todo)), initializer=_init_worker,
                                     initargs=(config.to_dict(), str(out), folders, label_paths, pools)) as pool:
                for sid, timing in pool.imap_unordered(_run_scene, todo):
                    scene_times[sid] = timing
                    if bar is not None:
                        bar.update(1)
        if bar is not None:
            bar.close()
    t_scenes = time.perf_counter() - t1
    done = [sid for sid, _, _ in jobs if (out / "scenes" / sid / "done.json").is_file()]
    timing = manifest["timing_s"]
    timing["last_run"] = {"labels": t_labels, "scenes": t_scenes, "new_scenes": len(scene_times),
                          "total": time.perf_counter() - t_start,
                          "per_scene_mean": float(np.mean([t["total"] for t in scene_times.values()])) if scene_times else None}
    timing.setdefault("runs", []).append(timing["last_run"])
    manifest["status"] = "complete" if len(done) == len(jobs) else f"partial ({len(done)}/{len(jobs)} scenes)"
    manifest["scenes_done"] = len(done)
    mpath.write_text(json.dumps(manifest, indent=1))
    return manifest

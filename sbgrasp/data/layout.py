"""On-disk layout of a generated dataset, and its readers (numpy only; no simulator).

::

    DIR/
      manifest.json                 every setting, seed, object label hash, timings, software versions
      splits.json                   {"train": [scene ids], "test_seen": [...], "test_similar": [...], "test_novel": [...]}
      objects/<name>.npz            per-object grasp labels (sbgrasp.data.annotate.ObjectLabels)
      scenes/<scene_id>/scene.json  split, seed, the sim SceneManifest, objects (name, instance label,
                                    T_world_obj of the *mesh* frame), camera poses
      scenes/<scene_id>/collision.npz   per object name: packed bits of the (P, V, A, D) scene-collision
                                    mask (gripper hits another object or the table), plus ``shape``
      scenes/<scene_id>/frames/<frame:04d>.npz
                                    depth / depth_clean (uint16, metres = value * depth_scale_m),
                                    segmentation (uint8 instance labels: 0 = table / background,
                                    k = k-th object of scene.json), intrinsics (fx, fy, cx, cy, W, H),
                                    T_world_cam (OpenCV), T_cam_obj (K, 4, 4) mesh-frame poses,
                                    clean_points (M, 3) float32 camera frame + clean_labels (M,) uint8
      scenes/<scene_id>/done.json   written last: the scene is complete (resume skips it)

Scene ids: ``train_0000``, ``test_seen_0000``, ``test_similar_0000``, ``test_novel_0000``.
Grasps for ``sbgrasp eval-ap`` live in ``GRASPS/<scene_id>/<frame:04d>.npy`` (N x 17, camera frame).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from sbgrasp.core.camera import CameraIntrinsics

MANIFEST = "manifest.json"
SPLITS_FILE = "splits.json"
SPLIT_NAMES = ("train", "test_seen", "test_similar", "test_novel")
#: object split (catalogue field) that each dataset split draws from
SPLIT_OBJECTS = {"train": "seen", "test_seen": "seen", "test_similar": "similar", "test_novel": "novel"}
DEPTH_SCALE_M = 1e-4  # uint16 depth unit: 0.1 mm, up to 6.55 m


def scene_id(split: str, index: int) -> str:
    return f"{split}_{index:04d}"


def frame_name(frame: int) -> str:
    return f"{frame:04d}"


def encode_depth(depth_m: np.ndarray) -> np.ndarray:
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.round(d / DEPTH_SCALE_M), 0, 65535).astype(np.uint16)


def decode_depth(depth_u16: np.ndarray, scale: float = DEPTH_SCALE_M) -> np.ndarray:
    return np.asarray(depth_u16, dtype=np.float32) * np.float32(scale)


@dataclass
class Frame:
    """One stored frame (see the module docstring)."""

    scene_id: str
    frame: int
    depth_m: np.ndarray
    depth_clean_m: np.ndarray
    segmentation: np.ndarray
    intrinsics: np.ndarray      # fx, fy, cx, cy, width, height
    T_world_cam: np.ndarray
    T_cam_obj: np.ndarray       # (K, 4, 4)
    object_names: list
    clean_points: np.ndarray
    clean_labels: np.ndarray

    @property
    def camera_intrinsics(self) -> CameraIntrinsics:
        """``intrinsics`` as a :class:`~sbgrasp.core.camera.CameraIntrinsics`."""
        return CameraIntrinsics.from_vector(self.intrinsics)

    @property
    def K(self) -> np.ndarray:
        return self.camera_intrinsics.K

    def cloud(self, clean: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(points (N, 3) camera frame, instance labels (N,))`` from the valid pixels of the depth."""
        depth = self.depth_clean_m if clean else self.depth_m
        pts, pix = self.camera_intrinsics.deproject(depth)
        return pts, self.segmentation[pix[:, 1], pix[:, 0]].astype(np.int64)


class DatasetDir:
    """Read access to a generated dataset folder."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        mpath = self.root / MANIFEST
        if not mpath.is_file():
            raise FileNotFoundError(f"{self.root} is not an sbgrasp dataset (no {MANIFEST}); "
                                    "create one with `sbgrasp data generate`")
        self.manifest = json.loads(mpath.read_text())
        spath = self.root / SPLITS_FILE
        self.splits = json.loads(spath.read_text()) if spath.is_file() else {}

    def scenes(self, split: str | None = None, complete_only: bool = True) -> list[str]:
        """Scene ids of a dataset split (``train``, ``test_seen``, ... or an object split name
        ``seen`` / ``similar`` / ``novel`` meaning its test split); all splits when None."""
        if split in ("seen", "similar", "novel"):
            split = f"test_{split}"
        if split is not None and split not in SPLIT_NAMES:
            raise ValueError(f"unknown split {split!r}; choose from {list(SPLIT_NAMES)} or seen/similar/novel")
        names = SPLIT_NAMES if split is None else (split,)
        out = []
        for s in names:
            for sid in self.splits.get(s, []):
                if not complete_only or (self.root / "scenes" / sid / "done.json").is_file():
                    out.append(sid)
        return out

    def scene_info(self, sid: str) -> dict:
        return _read_json(str(self.root / "scenes" / sid / "scene.json"))

    def frames(self, sid: str) -> list[int]:
        d = self.root / "scenes" / sid / "frames"
        return sorted(int(p.stem) for p in d.glob("*.npz"))

    def frame_path(self, sid: str, frame: int) -> Path:
        return self.root / "scenes" / sid / "frames" / f"{frame_name(frame)}.npz"

    def load_frame(self, sid: str, frame: int) -> Frame:
        info = self.scene_info(sid)
        with np.load(self.frame_path(sid, frame), allow_pickle=False) as z:
            scale = float(z["depth_scale_m"])
            return Frame(
                scene_id=sid, frame=int(frame),
                depth_m=decode_depth(z["depth"], scale),
                depth_clean_m=decode_depth(z["depth_clean"], scale),
                segmentation=z["segmentation"],
                intrinsics=z["intrinsics"].astype(np.float64),
                T_world_cam=z["T_world_cam"].astype(np.float64),
                T_cam_obj=z["T_cam_obj"].astype(np.float64),
                object_names=[o["name"] for o in info["objects"]],
                clean_points=z["clean_points"].astype(np.float32),
                clean_labels=z["clean_labels"].astype(np.int64),
            )

    def object_label_path(self, name: str) -> Path:
        return self.root / "objects" / f"{name}.npz"

    def object_mesh_path(self, name: str) -> Path:
        """The object's visual mesh as recorded in the manifest (falls back to the catalogue)."""
        rec = self.manifest.get("objects", {}).get(name, {})
        p = rec.get("mesh_path")
        if p and Path(p).is_file():
            return Path(p)
        from sbgrasp.catalogue import load_catalogue

        return Path(load_catalogue().get(name).visual_mesh_path)

    def scene_collision(self, sid: str, name: str) -> np.ndarray | None:
        """(P, V, A, D) bool scene-collision mask of object ``name`` in scene ``sid`` (None if absent)."""
        path = self.root / "scenes" / sid / "collision.npz"
        if not path.is_file():
            return None
        with np.load(path, allow_pickle=False) as z:
            if name not in z.files:
                return None
            shape = tuple(int(s) for s in z["shape__" + name])
            return np.unpackbits(z[name], count=int(np.prod(shape))).astype(bool).reshape(shape)

    @property
    def table_z_m(self) -> float:
        return float(self.manifest.get("table_z_m", 0.0))


@lru_cache(maxsize=256)
def _read_json(path: str) -> dict:
    return json.loads(Path(path).read_text())

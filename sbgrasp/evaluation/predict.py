"""Run a detector on the test frames of a generated dataset and write the grasp files ``eval-ap`` scores.

Layout written: ``OUT/<scene_id>/<frame:04d>.npy`` (GraspNet N x 17, camera frame,
score-sorted) plus ``OUT/predict.json`` (detector spec, dataset, frame count, seconds per
frame). Frames whose file already exists are skipped, so an interrupted run resumes and a
crash never loses the finished frames. Each frame's file is written atomically (temp file,
then rename).

The detector sees what the trial runner gives it: the stored noisy depth, the intrinsics,
the camera pose and the workspace box of the cell that generated the scene (world frame:
the table region ``workspace_centre_m +- workspace_size_m / 2``, 0.35 m high). Privileged
detectors (the oracle) are refused: the dataset has no simulator to ask.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

WORKSPACE_HEIGHT_M = 0.35


def frame_input(ds, sid: str, f: int, trial: int = 0):
    """The :class:`DetectorInput` of one stored frame (see the module docstring)."""
    from sbgrasp.detectors.base import DetectorInput
    from sbgrasp.sim.cell import CellConfig

    frame = ds.load_frame(sid, f)
    info = ds.scene_info(sid)
    c = np.asarray(info.get("workspace_centre_m") or CellConfig().workspace_centre_m, dtype=np.float64)
    half = np.asarray(CellConfig().workspace_size_m, dtype=np.float64) / 2
    lo = (float(c[0] - half[0]), float(c[1] - half[1]), float(c[2]))
    hi = (float(c[0] + half[0]), float(c[1] + half[1]), float(c[2] + WORKSPACE_HEIGHT_M))
    return DetectorInput(depth_m=frame.depth_m, intrinsics=frame.K, T_world_cam=frame.T_world_cam,
                         workspace_min_m=lo, workspace_max_m=hi, trial=trial, attempt=int(f))


def load_for_evaluation(spec: str, **kwargs):
    """:func:`sbgrasp.detectors.load_detector` for AP evaluation: a learned detector (``baseline``,
    ``full``, ``full+fs``, ``full+obs``, also as ``NAME@WEIGHTS``) emits one grasp per seed over
    every seed (``all_seeds=True``), as graspnet-baseline's evaluation does, and as the network
    made it: no deployment preference (``fit_width=False``, ``upright_power=0``, ``thin_parts=False``,
    and none of the can steps: ``centre_closing=False``, ``snap_upright_deg=0``, ``top_anchor=False``,
    ``narrow_way=False``;
    the Table 1 / 2 analogues score the networks, the trials score the deployed detectors). The
    trial runner keeps its own top-k of the default output."""
    from sbgrasp.detectors.learned import LEARNED_DETECTORS
    from sbgrasp.detectors.registry import load_detector

    if spec.partition("@")[0] in LEARNED_DETECTORS:
        kwargs.setdefault("all_seeds", True)
        kwargs.setdefault("fit_width", False)
        kwargs.setdefault("upright_power", 0.0)
        kwargs.setdefault("thin_parts", False)
        kwargs.setdefault("centre_closing", False)
        kwargs.setdefault("snap_upright_deg", 0.0)
        kwargs.setdefault("top_anchor", False)
        kwargs.setdefault("narrow_way", False)
    return load_detector(spec, **kwargs)


def predict_dataset(detector, data_dir: str | Path, out_dir: str | Path, splits=("seen", "similar", "novel"),
                    progress: bool = False, max_frames: int | None = None) -> dict:
    """Write ``detector``'s grasps for every test frame of ``splits``; returns the run record.

    ``detector``: a spec for :func:`load_for_evaluation` or a loaded detector.
    """
    from sbgrasp.data.layout import DatasetDir
    from sbgrasp.grasp import save_grasps

    det = load_for_evaluation(detector) if isinstance(detector, str) else detector
    if getattr(det, "privileged", False):
        raise ValueError(f"detector {det.name!r} needs privileged simulator state; a stored dataset has none")
    ds = DatasetDir(data_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    items = []
    for sp in splits:
        for k, sid in enumerate(ds.scenes(sp)):
            items += [(sid, f, k) for f in ds.frames(sid)]
    if max_frames is not None:
        items = items[:max_frames]
    todo = [it for it in items if not (out / it[0] / f"{it[1]:04d}.npy").is_file()]
    it = todo
    if progress:
        from tqdm import tqdm

        it = tqdm(todo, desc=f"predict {det.name}", unit="frame")
    times = []
    for sid, f, k in it:
        inp = frame_input(ds, sid, f, trial=k)
        t0 = time.perf_counter()
        grasps = det.detect(inp)
        times.append(time.perf_counter() - t0)
        path = out / sid / f"{f:04d}.npy"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.stem + ".tmp.npy")
        save_grasps(tmp, grasps)
        os.replace(tmp, path)
    record = {"detector": det.name, "data_dir": str(data_dir), "splits": list(splits), "frames": len(items),
              "frames_predicted_now": len(todo),
              "seconds_per_frame": float(np.mean(times)) if times else None}
    prev = out / "predict.json"
    if prev.is_file() and not times:
        record["seconds_per_frame"] = json.loads(prev.read_text()).get("seconds_per_frame")
    prev.write_text(json.dumps(record, indent=1))
    return record


def predict_and_evaluate(detector, data_dir: str | Path, grasps_dir: str | Path, progress: bool = False) -> dict:
    """:func:`predict_dataset` on all three test splits, then the ``eval-ap`` report (standard and
    scale AP) of the written files, with the prediction record under ``"predict"``."""
    from sbgrasp.evaluation.ap import APConfig, ScaleAPConfig, evaluate

    rec = predict_dataset(detector, data_dir, grasps_dir, progress=progress)
    report = evaluate(grasps_dir, data_dir, config=APConfig(), scale_config=ScaleAPConfig())
    report["predict"] = rec
    return report

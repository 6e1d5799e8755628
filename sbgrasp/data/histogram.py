"""The Scale Balanced Learning (SBL) width histogram and its weights.

T = 32 width bins with edges evenly spaced from 0.003 to 0.100 m. ``C_i`` counts
the training samples -- labelled grasp points seen in training frames (visible,
scene collisions applied) -- whose *best* grasp (highest score = smallest passing
mu over all views x angles x depths; first in index order on ties) has its width
in bin i; widths outside the edges go to the end bins. Weight
``W_i = 1 - ln(C_i / C_max)`` (empty bins count as 1); a sample without any valid
grasp (a negative) gets weight 1. The histogram is counted once over the training
set and stored as JSON (``sbgrasp data histogram``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

NUM_BINS = 32
WIDTH_MIN_M = 0.003
WIDTH_MAX_M = 0.100
HISTOGRAM_FILE = "sbl_histogram.json"


def bin_edges(num_bins: int = NUM_BINS, lo: float = WIDTH_MIN_M, hi: float = WIDTH_MAX_M) -> np.ndarray:
    return np.linspace(lo, hi, num_bins + 1)


def width_bins(widths: np.ndarray, edges: np.ndarray | None = None) -> np.ndarray:
    """Bin index (0..T-1) of each width; -1 for negatives (width < 0 marks "no valid grasp")."""
    e = bin_edges() if edges is None else np.asarray(edges)
    w = np.asarray(widths, dtype=np.float64)
    idx = np.clip(np.searchsorted(e, w, side="right") - 1, 0, len(e) - 2)
    return np.where(w < 0, -1, idx)


def best_widths(mu: np.ndarray, width: np.ndarray) -> np.ndarray:
    """(P,) width of each point's best grasp (smallest mu > 0 over V x A x D; -1 if none)."""
    P = mu.shape[0]
    if P == 0 or np.asarray(mu).size == 0:  # an object with no visible labelled point
        return np.full(P, -1.0, dtype=np.float32)
    m = np.asarray(mu, dtype=np.float32).reshape(P, -1)
    w = np.asarray(width, dtype=np.float32).reshape(P, -1)
    key = np.where(m > 0, m, np.inf)
    j = np.argmin(key, axis=1)
    out = w[np.arange(P), j].astype(np.float32)
    return np.where(np.isfinite(key[np.arange(P), j]), out, np.float32(-1.0))


def sbl_weights(counts: np.ndarray) -> np.ndarray:
    """W_i = 1 - ln(C_i / C_max), with empty bins counted as 1."""
    c = np.maximum(np.asarray(counts, dtype=np.float64), 1.0)
    return 1.0 - np.log(c / c.max())


def sample_weights(best_w: np.ndarray, histogram: dict) -> np.ndarray:
    """Per-sample SBL weight (negatives get 1)."""
    edges = np.asarray(histogram["edges_m"])
    weights = np.asarray(histogram["weights"], dtype=np.float32)
    b = width_bins(best_w, edges)
    return np.where(b >= 0, weights[np.maximum(b, 0)], np.float32(1.0)).astype(np.float32)


def compute_histogram(data_dir: str | Path, split: str = "train", visible_thresh_m: float = 0.01,
                      progress: bool = True) -> dict:
    """Count C_i over every frame of ``split`` (all visible labelled points, no random sampling)."""
    from scipy.spatial import cKDTree

    from sbgrasp.data.frame_labels import FrameLabelSource
    from sbgrasp.data.layout import DatasetDir

    ds = DatasetDir(data_dir)
    src = FrameLabelSource(ds)
    edges = bin_edges()
    counts = np.zeros(NUM_BINS, dtype=np.int64)
    negatives = 0
    n_frames = 0
    t0 = time.perf_counter()
    items = [(sid, f) for sid in ds.scenes(split) for f in ds.frames(sid)]
    it = items
    if progress:
        from tqdm import tqdm

        it = tqdm(items, desc="SBL histogram", unit="frame")
    for sid, f in it:
        frame = ds.load_frame(sid, f)
        pts, lab = frame.cloud()
        n_frames += 1
        for k, name in enumerate(frame.object_names):
            obj_pts = pts[lab == k + 1]
            if len(obj_pts) == 0:
                continue
            gp = src.points(name).astype(np.float64) @ frame.T_cam_obj[k][:3, :3].T + frame.T_cam_obj[k][:3, 3]
            d, _ = cKDTree(obj_pts).query(gp, k=1, distance_upper_bound=visible_thresh_m)
            vis = np.flatnonzero(np.isfinite(d))
            L = src.labels(name, sid, vis)
            bw = best_widths(L["mu"], L["width"])
            b = width_bins(bw, edges)
            negatives += int((b < 0).sum())
            counts += np.bincount(b[b >= 0], minlength=NUM_BINS)
    return {
        "num_bins": NUM_BINS, "edges_m": edges.tolist(), "counts": counts.tolist(),
        "weights": sbl_weights(counts).tolist(), "negatives": negatives, "frames": n_frames,
        "split": split, "visible_thresh_m": visible_thresh_m, "data_dir": str(data_dir),
        "dataset_config_hash": ds.manifest.get("config_hash"), "seconds": time.perf_counter() - t0,
    }


def save_histogram(hist: dict, path: str | Path) -> Path:
    path = Path(path)
    path.write_text(json.dumps(hist, indent=1))
    return path


def load_histogram(path: str | Path) -> dict:
    path = Path(path)
    if path.is_dir():
        path = path / HISTOGRAM_FILE
    h = json.loads(path.read_text())
    if len(h.get("weights", [])) != len(h.get("edges_m", [])) - 1:
        raise ValueError(f"{path}: malformed SBL histogram")
    return h

"""Noisy-clean Mix (NcM, training only), the augmentation of Ma and Huang, *Towards Scale Balanced
6-DoF Grasp Detection in Cluttered Scenes* (CoRL 2022).

For each instance label of a frame (the table / background, label 0, included),
keep that instance's noisy points with probability ``keep_noisy_p`` (0.75),
otherwise swap in its clean points (rendered from the meshes and poses, see
:func:`sbgrasp.data.generate.clean_cloud`); the caller then resamples to N and
augments. A label without clean points keeps its noisy points.
"""

from __future__ import annotations

import numpy as np


def noisy_clean_mix(noisy_pts: np.ndarray, noisy_labels: np.ndarray, clean_pts: np.ndarray,
                    clean_labels: np.ndarray, rng: np.random.Generator,
                    keep_noisy_p: float = 0.75) -> tuple[np.ndarray, np.ndarray, dict]:
    """``(points, labels, {label: "noisy" | "clean"})`` of the mixed cloud (unsampled)."""
    noisy_labels = np.asarray(noisy_labels)
    clean_labels = np.asarray(clean_labels)
    labels = np.union1d(np.unique(noisy_labels), np.unique(clean_labels))
    parts, labs, choice = [], [], {}
    for lab in labels:
        use_noisy = rng.random() < keep_noisy_p
        cm = clean_labels == lab
        if use_noisy or not cm.any():
            m = noisy_labels == lab
            choice[int(lab)] = "noisy"
            parts.append(noisy_pts[m])
            labs.append(noisy_labels[m])
        else:
            choice[int(lab)] = "clean"
            parts.append(clean_pts[cm])
            labs.append(clean_labels[cm])
    if not parts:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.int64), choice
    return np.concatenate(parts).astype(np.float32), np.concatenate(labs).astype(np.int64), choice

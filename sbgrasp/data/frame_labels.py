"""The labels of a generated dataset's objects, frame by frame: :class:`FrameLabelSource`.

Reads the per-object label files (:mod:`sbgrasp.data.annotate`) of a :class:`~sbgrasp.data.layout.DatasetDir`
and applies the scene collisions of each scene. Used by the training samples
(:mod:`sbgrasp.data.dataset`), the SBL histogram (:mod:`sbgrasp.data.histogram`) and the
ground-truth grasps of stored frames (:mod:`sbgrasp.data.groundtruth`).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from sbgrasp.data.annotate import ObjectLabels, decode_mu
from sbgrasp.data.layout import DatasetDir
from sbgrasp.grasp import jaw_opening


class FrameLabelSource:
    """Per-object labels (object frame) of a dataset, with self- and scene collisions applied.

    Keeps compact copies in memory (uint8 mu codes, float16 widths, uint8 tolerance);
    ``labels(name, scene, idx)`` decodes only the requested points.
    """

    def __init__(self, ds: DatasetDir, max_scenes_cached: int = 16):
        self.ds = ds
        self._obj: dict[str, dict] = {}
        self._coll: OrderedDict = OrderedDict()
        self._max_scenes = max_scenes_cached

    def _compact(self, name: str) -> dict:
        if name not in self._obj:
            lab = ObjectLabels.load(self.ds.object_label_path(name))
            cfg = lab.config
            code = np.where(lab.self_collision, np.uint8(0), lab.mu_code).astype(np.uint8)
            # the training width is the jaw opening (sbgrasp.grasp: one width definition)
            opening = jaw_opening(lab.width.astype(np.float32), cfg.jaw_clearance_m, cfg.max_width_m)
            self._obj[name] = {"points": lab.points.astype(np.float32), "code": code,
                               "width": opening.astype(np.float16), "tol": lab.tolerance_mm,
                               "grid": cfg.mu_grid, "shape": code.shape}
        return self._obj[name]

    def points(self, name: str) -> np.ndarray:
        return self._compact(name)["points"]

    def shape(self, name: str) -> tuple:
        return self._compact(name)["shape"]

    def scene_collision(self, sid: str, name: str) -> np.ndarray | None:
        key = (sid, name)
        if key not in self._coll:
            self._coll[key] = self.ds.scene_collision(sid, name)
            while len(self._coll) > self._max_scenes * 10:
                self._coll.popitem(last=False)
        return self._coll[key]

    def codes(self, name: str, sid: str | None, idx: np.ndarray | None = None, float_dtype=np.float16) -> dict:
        """Compact labels of points ``idx`` (all if None): ``{"code" uint8, "width" (opening, m),
        "tolerance" (m)}``, each (n, V, A, D), scene collisions applied; ``"grid"`` the mu grid.
        Widths and tolerances in ``float_dtype`` (float16: the trainer's compact samples)."""
        c = self._compact(name)
        sel = slice(None) if idx is None else np.asarray(idx, dtype=np.int64)
        code = c["code"][sel].copy()
        if sid is not None:
            coll = self.scene_collision(sid, name)
            if coll is not None:
                code[coll[sel]] = 0
        tol = c["tol"][sel].astype(float_dtype) * float_dtype(1e-3)
        tol[code == 0] = 0
        return {"code": code, "width": c["width"][sel].astype(float_dtype), "tolerance": tol, "grid": c["grid"]}

    def labels(self, name: str, sid: str | None, idx: np.ndarray | None = None) -> dict:
        """``{"mu", "width", "tolerance"}`` (n, V, A, D) float32 of points ``idx`` (all if None).

        ``width`` is the jaw opening (contact width + the labels' clearance on each side, the
        width the labels were collision-checked at; :func:`sbgrasp.grasp.jaw_opening`)."""
        c = self.codes(name, sid, idx, float_dtype=np.float32)
        return {"mu": decode_mu(c["code"], c["grid"]), "width": c["width"], "tolerance": c["tolerance"]}

    def object_labels(self, name: str, sid: str | None):
        """All points' labels as a simple namespace (points, mu, width, tolerance)."""
        from types import SimpleNamespace

        d = self.labels(name, sid)
        return SimpleNamespace(points=self.points(name).astype(np.float64), **d)

"""Detector registry: built-in names, ``module:callable`` user detectors and precomputed ``.npy`` grasps."""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Callable

import numpy as np

from sbgrasp.detectors.base import DetectorInput
from sbgrasp.grasp import GraspFormatError, load_grasps, sort_by_score, validate_grasp_array

_FACTORIES: dict[str, Callable[..., object]] = {}


def register_detector(name: str, factory: Callable[..., object]) -> None:
    """Make ``factory(**kwargs)`` available as detector ``name``."""
    _FACTORIES[name] = factory


_BUILTINS_LOADED = False


def _builtin() -> None:
    # a flag, not "any factory registered": importing a detector module that registers itself
    # (e.g. sbgrasp.detectors.learned) must not hide the built-in ones
    global _BUILTINS_LOADED
    if _BUILTINS_LOADED:
        return
    _BUILTINS_LOADED = True
    from sbgrasp.detectors.antipodal import AntipodalDetector
    from sbgrasp.detectors.oracle import OracleDetector
    from sbgrasp.detectors.physics_oracle import PhysicsOracleDetector

    register_detector("antipodal", AntipodalDetector)
    register_detector("oracle", OracleDetector)
    register_detector("physics-oracle", PhysicsOracleDetector)
    import importlib.util

    # the learned detectors (torch) register themselves when their module is part of the package
    if importlib.util.find_spec("sbgrasp.detectors.learned") is not None:
        importlib.import_module("sbgrasp.detectors.learned")


def available_detectors() -> list[str]:
    _builtin()
    return sorted(_FACTORIES)


class NpyDetector:
    """Reads precomputed grasps: ``DIR/trial{T:04d}_attempt{A:02d}.npy`` (camera frame, GraspNet format).

    A missing file means the detector had no grasp for that attempt.
    """

    privileged = False

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise FileNotFoundError(f"grasp folder not found: {self.folder}")
        self.name = f"npy:{self.folder}"

    def path_for(self, trial: int, attempt: int) -> Path:
        return self.folder / f"trial{trial:04d}_attempt{attempt:02d}.npy"

    def detect(self, inp: DetectorInput) -> np.ndarray:
        p = self.path_for(inp.trial, inp.attempt)
        if not p.exists():
            return np.zeros((0, 17))
        return sort_by_score(load_grasps(p))


class CheckedDetector:
    """Wraps any detector: validates and score-sorts its output, with a clear error naming it."""

    def __init__(self, inner, spec: str):
        self.inner = inner
        self.spec = spec
        self.name = getattr(inner, "name", spec)
        self.privileged = bool(getattr(inner, "privileged", False))
        self.rehearses = self.privileged and bool(getattr(inner, "rehearses", False))

    @property
    def last_stats(self) -> dict | None:
        """What the detector reports about its last call (``last_stats`` or ``last_counts``), if anything."""
        stats = getattr(self.inner, "last_stats", None)
        if stats is None:
            stats = getattr(self.inner, "last_counts", None)
        return dict(stats) if stats else None

    def detect(self, inp: DetectorInput) -> np.ndarray:
        out = self.inner.detect(inp) if hasattr(self.inner, "detect") else self.inner(inp)
        if out is None:
            return np.zeros((0, 17))
        try:
            arr = validate_grasp_array(np.asarray(out, dtype=np.float64), rotation_tol=1e-2)
        except GraspFormatError as exc:
            raise GraspFormatError(f"detector {self.name!r} returned malformed grasps: {exc}") from exc
        return sort_by_score(arr)


def load_detector(spec: str, **kwargs) -> CheckedDetector:
    """A detector from a registered name, ``NAME@WEIGHTS``, ``module:callable`` or ``npy:DIR``.

    ``NAME@WEIGHTS`` loads a learned detector (``baseline``, ``full``, ``full+fs``, ``full+obs``)
    from another checkpoint, e.g. ``full@runs/train/full/final.pt``.

    ``module:callable`` names a detector class (built with ``kwargs``), a detector
    object (with ``detect``), or a plain function ``inp -> (N, 17) array``.
    """
    _builtin()
    if "@" in spec and not spec.startswith("npy:"):
        # NAME@WEIGHTS: a learned detector (baseline, full, full+fs, ...) with other weights
        name, _, weights = spec.partition("@")
        if name not in _FACTORIES:
            raise ValueError(f"unknown detector {name!r} in {spec!r}; known: {', '.join(available_detectors())}")
        if not Path(weights).is_file():
            raise FileNotFoundError(f"detector {spec!r}: no weights file {weights}")
        det = _FACTORIES[name](weights=weights, **kwargs)
        det.name = spec
        return CheckedDetector(det, spec)
    if spec.startswith("npy:"):
        return CheckedDetector(NpyDetector(spec[4:]), spec)
    if spec in _FACTORIES:
        return CheckedDetector(_FACTORIES[spec](**kwargs), spec)
    if ":" in spec:
        mod_name, _, attr = spec.partition(":")
        try:
            module = importlib.import_module(mod_name)
        except ImportError as exc:
            raise ValueError(f"cannot import detector module {mod_name!r}: {exc}") from exc
        try:
            obj = getattr(module, attr)
        except AttributeError:
            raise ValueError(f"module {mod_name!r} has no attribute {attr!r}") from None
        # a class (instantiated with kwargs), an object with .detect, or a function inp -> grasps
        inst = obj(**kwargs) if isinstance(obj, type) else obj
        if not (hasattr(inst, "detect") or callable(inst)):
            raise ValueError(f"{spec!r} is neither a detector nor a callable")
        return CheckedDetector(inst, spec)
    raise ValueError(f"unknown detector {spec!r}; known: {', '.join(available_detectors())}, "
                     "or give module:callable or npy:DIR")

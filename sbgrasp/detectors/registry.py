"""Detector registry: built-in names, ``module:callable`` user detectors, precomputed ``.npy`` grasps
and detectors served over a socket (``remote:HOST:PORT``).

The built-in detectors (``antipodal``, ``oracle``, ``physics-oracle`` and, when the package has
them, the learned ``baseline`` / ``full`` / ``full+fs`` / ``full+obs``) are always known, whatever
was imported or registered first; a name registered with :func:`register_detector` wins over a
built-in of the same name. Spec errors raise :class:`DetectorSpecError` (a ``ValueError``) with
a one-line message: unknown names, unknown keyword arguments (the message lists the ones the
detector takes), missing or unreadable weights.
"""

from __future__ import annotations

import importlib
import inspect
import re
from pathlib import Path
from typing import Callable

import numpy as np

from sbgrasp.detectors.base import DetectorInput
from sbgrasp.grasp import GraspFormatError, load_grasps, sort_by_score, validate_grasp_array

_FACTORIES: dict[str, Callable[..., object]] = {}
# the keyword arguments of factories whose own signature hides them (``**kw`` wrappers)
_KEYWORDS: dict[str, tuple[str, ...]] = {}

BUILTIN_DETECTORS = ("antipodal", "oracle", "physics-oracle")
LEARNED_DETECTORS = ("baseline", "full", "full+fs", "full+obs")


class DetectorSpecError(ValueError):
    """A detector spec (name, ``NAME@WEIGHTS``, ``module:callable``, ``npy:DIR``) or its keyword
    arguments cannot be used."""


class DetectorFileNotFoundError(DetectorSpecError, FileNotFoundError):
    """A file or folder a detector spec names (weights, ``npy:DIR``) does not exist."""


def register_detector(name: str, factory: Callable[..., object], keywords=None) -> None:
    """Make ``factory(**kwargs)`` available as detector ``name``.

    ``keywords``: the keyword arguments the factory takes, where its signature does not say
    (a ``**kwargs`` wrapper); used to refuse unknown ones with a clear message.
    """
    if not isinstance(name, str) or not name:
        raise TypeError(f"detector name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise TypeError(f"detector factory for {name!r} must be callable, got {type(factory).__name__}")
    _FACTORIES[name] = factory
    if keywords is not None:
        _KEYWORDS[name] = tuple(keywords)
    else:
        _KEYWORDS.pop(name, None)


_BUILTINS_LOADED = False


def _builtin() -> None:
    """Register the built-in detectors once. A flag, not "any factory registered": a user's
    ``register_detector`` call before the first lookup must not hide the built-in ones; and a
    name the user registered before the built-ins loaded keeps the user's factory."""
    global _BUILTINS_LOADED
    if _BUILTINS_LOADED:
        return
    _BUILTINS_LOADED = True
    before = dict(_FACTORIES)
    before_kw = dict(_KEYWORDS)
    try:
        from sbgrasp.detectors.antipodal import AntipodalDetector
        from sbgrasp.detectors.oracle import OracleDetector
        from sbgrasp.detectors.physics_oracle import PhysicsOracleDetector

        _FACTORIES["antipodal"] = AntipodalDetector
        _FACTORIES["oracle"] = OracleDetector
        _FACTORIES["physics-oracle"] = PhysicsOracleDetector
        import importlib.util

        # the learned detectors, when their module is part of the package (torch loads when one is built)
        if importlib.util.find_spec("sbgrasp.detectors.learned") is not None:
            from sbgrasp.detectors import learned

            # their factories are ``make(**kw)`` wrappers of LearnedDetector(variant, strategy, ...)
            params = _named_parameters(learned.LearnedDetector)
            kw = None if params is None else tuple(n for n in params if n not in ("variant", "strategy"))
            for name, factory in learned.factories().items():
                _FACTORIES[name] = factory
                if kw is not None:
                    _KEYWORDS[name] = kw
    except BaseException:
        _BUILTINS_LOADED = False
        raise
    # names registered before the built-ins were loaded keep their (user's) factory
    for name, factory in before.items():
        if _FACTORIES.get(name) is not factory:
            _FACTORIES[name] = factory
            if name in before_kw:
                _KEYWORDS[name] = before_kw[name]
            else:
                _KEYWORDS.pop(name, None)


def _named_parameters(factory) -> tuple[str, ...] | None:
    """The keyword arguments ``factory`` accepts, or None when it takes any (``**kwargs``) or
    its signature cannot be read."""
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return None
    names = []
    for p in sig.parameters.values():
        if p.kind == inspect.Parameter.VAR_KEYWORD:
            return None
        if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY):
            names.append(p.name)
    return tuple(names)


def detector_keywords(name: str) -> tuple[str, ...] | None:
    """The keyword arguments registered detector ``name`` takes (None: unknown, any accepted)."""
    _builtin()
    if name not in _FACTORIES:
        raise DetectorSpecError(f"unknown detector {name!r}; known: {', '.join(available_detectors())}")
    if name in _KEYWORDS:
        return _KEYWORDS[name]
    return _named_parameters(_FACTORIES[name])


def _check_keywords(what: str, accepted: tuple[str, ...] | None, kwargs: dict) -> None:
    if accepted is None:
        return
    unknown = [k for k in kwargs if k not in accepted]
    if unknown:
        takes = ", ".join(accepted) if accepted else "none"
        raise DetectorSpecError(f"detector {what} takes no keyword argument {', '.join(map(repr, unknown))}; "
                                f"it takes: {takes}")


_UNEXPECTED_KW = re.compile(r"unexpected keyword argument '([^']+)'")


def _build(what: str, factory, kwargs: dict):
    """``factory(**kwargs)``; a TypeError about one of ``kwargs`` becomes a DetectorSpecError."""
    try:
        return factory(**kwargs)
    except TypeError as exc:
        m = _UNEXPECTED_KW.search(str(exc))
        if m and m.group(1) in kwargs:
            raise DetectorSpecError(f"detector {what} takes no keyword argument {m.group(1)!r}") from exc
        raise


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
    """A detector from a registered name, ``NAME@WEIGHTS``, ``module:callable``, ``npy:DIR`` or
    ``remote:HOST:PORT``.

    ``NAME@WEIGHTS`` loads a learned detector (``baseline``, ``full``, ``full+fs``, ``full+obs``)
    from another checkpoint, e.g. ``full@runs/train/full/final.pt``.

    ``module:callable`` names a detector class (built with ``kwargs``), a detector
    object (with ``detect``), or a plain function ``inp -> (N, 17) array``.

    ``remote:HOST:PORT`` is a detector served over a socket (:mod:`sbgrasp.detectors.remote`;
    ``kwargs`` are the client's options, e.g. ``timeout_s``, ``send_privileged``); it connects and
    handshakes here, so an absent server raises
    :class:`~sbgrasp.detectors.remote.RemoteDetectorError` (a ``ConnectionError``).

    Raises :class:`DetectorSpecError` (a ValueError) for a spec or keyword arguments it cannot use.
    """
    _builtin()
    if not isinstance(spec, str) or not spec.strip():
        raise DetectorSpecError(f"a detector spec must be a non-empty string, got {spec!r}")
    if spec.startswith("remote:"):
        # a detector served over a socket (sbgrasp serve-detector / remote_server.serve); reading
        # CheckedDetector's ``privileged`` handshakes, so a server that is not there fails here
        # with a RemoteDetectorError (a ConnectionError) naming host:port
        from sbgrasp.detectors.remote import load_remote

        try:
            remote = load_remote(spec, **kwargs)
        except ValueError as exc:
            raise DetectorSpecError(str(exc)) from exc
        return CheckedDetector(remote, spec)
    if "@" in spec and not spec.startswith("npy:"):
        # NAME@WEIGHTS: a learned detector (baseline, full, full+fs, ...) with other weights
        name, _, weights = spec.partition("@")
        if name not in _FACTORIES:
            raise DetectorSpecError(f"unknown detector {name!r} in {spec!r}; NAME@WEIGHTS takes one of: "
                                    f"{', '.join(_weighted_detectors()) or 'none (no learned detectors)'}")
        accepted = detector_keywords(name)
        if accepted is not None and "weights" not in accepted:
            raise DetectorSpecError(f"detector {name!r} takes no weights; NAME@WEIGHTS takes one of: "
                                    f"{', '.join(_weighted_detectors()) or 'none'}")
        if "weights" in kwargs:
            raise DetectorSpecError(f"detector {spec!r}: give the weights once, in the spec or as weights=...")
        if not weights:
            raise DetectorSpecError(f"detector {spec!r}: no weights file after '@'")
        wpath = Path(weights)
        if wpath.is_dir():
            raise DetectorSpecError(f"detector {spec!r}: {weights} is a directory, not a weights file")
        if not wpath.is_file():
            raise DetectorFileNotFoundError(f"detector {spec!r}: no weights file {weights}")
        _check_keywords(repr(name), accepted, kwargs)
        try:
            det = _build(repr(name), _FACTORIES[name], dict(kwargs, weights=weights))
        except DetectorSpecError:
            raise
        except (ValueError, OSError, EOFError, RuntimeError) as exc:  # corrupt / foreign checkpoint
            raise DetectorSpecError(f"detector {spec!r}: cannot use weights {weights}: {_why(exc)}") from exc
        det.name = spec
        return CheckedDetector(det, spec)
    if spec.startswith("npy:"):
        if kwargs:
            raise DetectorSpecError(f"detector npy:DIR takes no keyword arguments, got {', '.join(kwargs)}")
        try:
            return CheckedDetector(NpyDetector(spec[4:]), spec)
        except FileNotFoundError as exc:
            raise DetectorFileNotFoundError(str(exc)) from exc
    if spec in _FACTORIES:
        _check_keywords(repr(spec), detector_keywords(spec), kwargs)
        return CheckedDetector(_build(repr(spec), _FACTORIES[spec], kwargs), spec)
    if ":" in spec:
        mod_name, _, attr = spec.partition(":")
        if not mod_name or not attr:
            raise DetectorSpecError(f"detector {spec!r}: give module:callable, e.g. mypkg.mymodule:MyDetector")
        try:
            module = importlib.import_module(mod_name)
        except ImportError as exc:
            raise DetectorSpecError(f"cannot import detector module {mod_name!r}: {exc}") from exc
        obj = module
        for part in attr.split("."):
            try:
                obj = getattr(obj, part)
            except AttributeError:
                raise DetectorSpecError(f"module {mod_name!r} has no attribute {attr!r}") from None
        # a class (instantiated with kwargs), an object with .detect, or a function inp -> grasps
        if isinstance(obj, type):
            _check_keywords(repr(spec), _named_parameters(obj), kwargs)
            inst = _build(repr(spec), obj, kwargs)
        else:
            if kwargs:
                raise DetectorSpecError(f"detector {spec!r} is not a class, so it takes no keyword arguments "
                                        f"(got {', '.join(kwargs)})")
            inst = obj
        if not (hasattr(inst, "detect") or callable(inst)):
            raise DetectorSpecError(f"{spec!r} is neither a detector nor a callable")
        return CheckedDetector(inst, spec)
    raise DetectorSpecError(f"unknown detector {spec!r}; known: {', '.join(available_detectors())}, "
                            "or give NAME@WEIGHTS, module:callable, npy:DIR or remote:HOST:PORT")


def _first_sentence(text: str) -> str:
    text = " ".join(str(text).split())
    m = re.search(r"[.!?](\s|$)", text)
    return text[: m.start()] if m else text


def _why(exc: BaseException) -> str:
    """A short reason for a failed weights load: the root cause's type and first sentence (torch's
    own messages run to several sentences of advice that does not apply to a corrupt file)."""
    cause = exc.__cause__
    if cause is not None:
        return f"not a readable checkpoint ({type(cause).__name__}: {_first_sentence(cause) or '-'})"
    return _first_sentence(exc) or type(exc).__name__


def _weighted_detectors() -> list[str]:
    """Registered detectors that take ``weights`` (the ones NAME@WEIGHTS works for)."""
    out = []
    for name in sorted(_FACTORIES):
        kw = _KEYWORDS.get(name, _named_parameters(_FACTORIES[name]))
        if kw is not None and "weights" in kw:
            out.append(name)
    return out

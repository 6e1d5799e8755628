"""Grasps in the GraspNet 17-float convention, used by every layer.

Gripper frame (GraspNet): x = approach direction (into the object), y = closing
direction (fingers at +-width/2 along y), z = finger "height" direction.
A grasp row is 17 floats, in this order::

    score, width [m], height [m], depth [m], rotation (3x3 row-major, 9),
    translation (3) [m], object_id (-1 if none)

The translation is the grasp point; the fingertips sit at x = depth in the
grasp frame. Rotation columns are the gripper axes expressed in the frame the
grasp is given in (camera or world).

**Width** is one quantity everywhere: the jaw opening the gripper is commanded to before it
closes (metres, 0..0.10). A labelled grasp's opening is its contact width (the distance
the closing jaws travel to touch both contacts, from the grasp centre) plus
``JAW_CLEARANCE_M`` on each side, capped at 0.10 (:func:`jaw_opening`). The labels are
collision-checked at that opening, the learned models regress it, decoding reads it
unscaled, the detectors' collision checks and the AP evaluator test it, and the cell opens
to exactly it.
"""

from __future__ import annotations

import numbers
from collections.abc import Iterator, Mapping, Set
from dataclasses import dataclass

import numpy as np

GRASP_ARRAY_LEN = 17
MAX_WIDTH_M = 0.10
MAX_DEPTH_M = 0.04  # the deepest fingertip offset GraspNet labels use (its last depth bin)
GRASP_HEIGHT_M = 0.02
DEPTH_BINS_M = (0.01, 0.02, 0.03, 0.04)
NUM_VIEWS = 300
NUM_ANGLES = 12
JAW_CLEARANCE_M = 0.005  # per side, between a jaw and its contact when the gripper is opened

# column slices of the 17-float row
SCORE, WIDTH, HEIGHT, DEPTH = 0, 1, 2, 3
ROT = slice(4, 13)
TRANS = slice(13, 16)
OBJECT_ID = 16


def jaw_opening(contact_width_m, clearance_m: float = JAW_CLEARANCE_M, max_width_m: float = MAX_WIDTH_M):
    """The jaw opening (m) of grasps whose contact width is ``contact_width_m`` (numpy array or
    scalar): contact width + 2 x clearance, capped at ``max_width_m``; 0 stays 0 (no contact)."""
    w = np.asarray(contact_width_m, dtype=np.float64)
    out = np.where(w > 0, np.minimum(w + 2.0 * clearance_m, max_width_m), 0.0)
    return out if out.ndim else float(out)


class GraspFormatError(ValueError):
    """A grasp (or grasp array) is malformed: wrong type, shape, non-finite, bad rotation or width."""


_MAX_NESTING = 4  # a grasp array is at most 2-D; deeper (or self-referencing) lists are refused


def _type_name(value) -> str:
    return type(value).__name__


def _short_repr(value, limit: int = 40) -> str:
    try:
        text = repr(value)
    except Exception:  # a broken __repr__ must not replace the real error
        text = f"<{_type_name(value)}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_elements(value, what: str, depth: int = 0) -> None:
    """Refuse anything but real numbers (and arrays of them) inside nested lists / tuples."""
    if isinstance(value, (list, tuple)):
        if depth >= _MAX_NESTING:
            raise GraspFormatError(f"{what}: sequences nested more than {_MAX_NESTING} deep")
        for v in value:
            _check_elements(v, what, depth + 1)
    elif isinstance(value, np.ndarray):
        _check_array(value, what)
    elif isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise GraspFormatError(f"{what}: holds a {_type_name(value)} ({_short_repr(value)}), not a real number")


def _check_array(arr: np.ndarray, what: str) -> None:
    if isinstance(arr, np.ma.MaskedArray):
        raise GraspFormatError(f"{what}: masked arrays are refused (fill or compress the mask first)")
    kind = arr.dtype.kind
    if kind == "O":
        for v in arr.flat:
            _check_elements(v, what, _MAX_NESTING)
    elif kind not in "iuf":
        raise GraspFormatError(f"{what}: dtype {arr.dtype} is not a real number type "
                               "(complex, boolean, string and structured arrays are refused)")


def as_real_array(value, what: str = "grasp array") -> np.ndarray:
    """``value`` (a numpy array, a nested list / tuple of real numbers or a real scalar) as float64.

    Raises :class:`GraspFormatError` instead of letting numpy coerce or choke: strings, bytes,
    mappings, sets, iterators / generators, arbitrary objects, booleans, complex, masked and
    structured arrays, ragged or too deeply nested sequences, ints too large for a float.
    Values are not checked for finiteness here.
    """
    try:
        return _as_real_array(value, what)
    except GraspFormatError:
        raise
    except Exception as exc:  # ragged lists, ints beyond float range, a broken __array__ or __getattr__
        raise GraspFormatError(f"{what} cannot be read as an array of real numbers: {exc}") from exc


def _as_real_array(value, what: str) -> np.ndarray:
    if isinstance(value, (str, bytes, bytearray, memoryview, Mapping, Set, Iterator)):
        raise GraspFormatError(f"{what} must be a numpy array or a list / tuple of real numbers, "
                               f"got a value of type {_type_name(value)}")
    if isinstance(value, np.ndarray):
        _check_array(value, what)
    elif isinstance(value, (list, tuple)) or isinstance(value, numbers.Real):
        _check_elements(value, what)
    elif hasattr(value, "__array__"):  # torch tensors and other array-likes
        value = np.asarray(value)
        _check_array(value, what)
    else:
        raise GraspFormatError(f"{what} must be a numpy array or a list / tuple of real numbers, "
                               f"got a value of type {_type_name(value)}")
    with np.errstate(over="ignore", invalid="ignore"):
        return np.asarray(value, dtype=np.float64)


def _real_scalar(value, what: str) -> float:
    try:  # numbers, numpy scalars and 0-d arrays (or tensors)
        numeric = isinstance(value, (numbers.Real, np.ndarray)) or hasattr(value, "__array__")
    except Exception:  # a __getattr__ that raises
        numeric = False
    if not numeric or isinstance(value, (bool, np.bool_, str, bytes)):
        raise GraspFormatError(f"{what} must be a real number, got {_short_repr(value)} "
                               f"(type {_type_name(value)})")
    arr = as_real_array(value, what)
    if arr.shape != ():
        raise GraspFormatError(f"{what} must be one real number, got shape {arr.shape}")
    return float(arr)


@dataclass(frozen=True)
class Grasp:
    """One parallel-jaw grasp.

    rotation: 3x3 matrix whose columns are the gripper x (approach), y (closing),
    z axes in the reference frame; translation: grasp point in metres;
    width: jaw opening in metres (0..0.10); depth: fingertip offset along x in metres.
    """

    rotation: np.ndarray
    translation: np.ndarray
    width: float
    depth: float = 0.02
    score: float = 1.0
    height: float = GRASP_HEIGHT_M
    object_id: int = -1

    @property
    def approach(self) -> np.ndarray:
        """Approach direction (gripper x axis) in the reference frame."""
        return np.asarray(self.rotation)[:, 0]

    @property
    def closing(self) -> np.ndarray:
        """Closing direction (gripper y axis) in the reference frame."""
        return np.asarray(self.rotation)[:, 1]

    def to_array(self) -> np.ndarray:
        """The 17-float GraspNet row; :class:`GraspFormatError` names a field that is not numeric
        or has the wrong shape (values are checked by :func:`validate_grasp_array`)."""
        row = np.zeros(GRASP_ARRAY_LEN, dtype=np.float64)
        for name, col in (("score", SCORE), ("width", WIDTH), ("height", HEIGHT), ("depth", DEPTH),
                          ("object_id", OBJECT_ID)):
            row[col] = _real_scalar(getattr(self, name), f"grasp {name}")
        R = as_real_array(self.rotation, "grasp rotation")
        if R.shape not in ((3, 3), (9,)):
            raise GraspFormatError(f"grasp rotation must be 3x3, got shape {R.shape}")
        t = as_real_array(self.translation, "grasp translation")
        if t.size != 3 or t.ndim > 2:
            raise GraspFormatError(f"grasp translation must have 3 values, got shape {t.shape}")
        row[ROT] = R.reshape(9)
        row[TRANS] = t.reshape(3)
        return row

    @classmethod
    def from_array(cls, row: np.ndarray) -> "Grasp":
        """Build a grasp from one 17-float row (validated)."""
        arr = as_real_array(row, "grasp row")
        if arr.size != GRASP_ARRAY_LEN or arr.ndim > 2:
            raise GraspFormatError(f"a grasp row has {GRASP_ARRAY_LEN} values in the GraspNet format, "
                                   f"got shape {arr.shape}")
        row = validate_grasp_array(arr.reshape(1, -1))[0]
        return cls(
            rotation=row[ROT].reshape(3, 3).copy(),
            translation=row[TRANS].copy(),
            width=float(row[WIDTH]),
            depth=float(row[DEPTH]),
            score=float(row[SCORE]),
            height=float(row[HEIGHT]),
            object_id=int(row[OBJECT_ID]),
        )

    def pose(self) -> np.ndarray:
        """4x4 homogeneous transform of the grasp frame in the reference frame."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.translation
        return T

    def transformed(self, T_new_ref: np.ndarray) -> "Grasp":
        """The same grasp expressed in another frame (``T_new_ref`` maps ref -> new)."""
        T = np.asarray(T_new_ref, dtype=np.float64)
        return Grasp(
            rotation=T[:3, :3] @ np.asarray(self.rotation),
            translation=T[:3, :3] @ np.asarray(self.translation) + T[:3, 3],
            width=self.width,
            depth=self.depth,
            score=self.score,
            height=self.height,
            object_id=self.object_id,
        )


def validate_grasp_array(
    grasps: np.ndarray, *, rotation_tol: float = 1e-3, max_width_m: float = MAX_WIDTH_M,
    max_depth_m: float | None = None,
) -> np.ndarray:
    """Check an N x 17 GraspNet array and return it as float64.

    Raises :class:`GraspFormatError` naming the first problem: not an array of real
    numbers (see :func:`as_real_array`), wrong shape, non-finite values, a rotation
    that is not orthonormal with det +1, a width outside [0, max_width_m] or a depth
    outside [0, max_depth_m] (no upper limit when None).
    """
    arr = as_real_array(grasps, "grasp array")
    if arr.ndim == 1 and arr.shape[0] == GRASP_ARRAY_LEN:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != GRASP_ARRAY_LEN:
        raise GraspFormatError(
            f"grasp array must have shape (N, {GRASP_ARRAY_LEN}) in the GraspNet format, got {arr.shape}"
        )
    if arr.shape[0] == 0:
        return arr
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise GraspFormatError(f"grasp {int(np.argmax(bad))} has non-finite values")
    R = arr[:, ROT].reshape(-1, 3, 3)
    with np.errstate(all="ignore"):  # huge entries overflow: refused by the comparison all the same
        ortho_err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
    bad = ~(ortho_err <= rotation_tol) | ~(det > 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise GraspFormatError(
            f"grasp {i}: rotation is not a proper rotation matrix "
            f"(max |R^T R - I| = {ortho_err[i]:.3g}, det = {det[i]:.3g})"
        )
    w = arr[:, WIDTH]
    bad = (w < 0) | (w > max_width_m + 1e-6)  # float32 files store 0.10 as 0.1000000015
    if bad.any():
        i = int(np.argmax(bad))
        raise GraspFormatError(f"grasp {i}: width {w[i]:.4f} m is outside [0, {max_width_m}] m")
    bad = arr[:, DEPTH] < 0
    if bad.any():
        raise GraspFormatError(f"grasp {int(np.argmax(bad))}: negative depth {arr[int(np.argmax(bad)), DEPTH]}")
    if max_depth_m is not None:
        d = arr[:, DEPTH]
        bad = d > max_depth_m + 1e-6
        if bad.any():
            i = int(np.argmax(bad))
            raise GraspFormatError(f"grasp {i}: depth {d[i]:.4g} m is outside [0, {max_depth_m}] m")
    return arr


def sort_by_score(grasps: np.ndarray) -> np.ndarray:
    """Return the N x 17 array sorted by descending score (stable)."""
    arr = np.asarray(grasps)
    if arr.shape[0] == 0:
        return arr
    return arr[np.argsort(-arr[:, SCORE], kind="stable")]


def transform_grasp_array(grasps: np.ndarray, T_new_ref: np.ndarray) -> np.ndarray:
    """Express an N x 17 grasp array in another frame (``T_new_ref`` maps ref -> new)."""
    arr = np.array(grasps, dtype=np.float64, copy=True)
    if arr.shape[0] == 0:
        return arr
    T = np.asarray(T_new_ref, dtype=np.float64)
    R = arr[:, ROT].reshape(-1, 3, 3)
    arr[:, ROT] = (T[:3, :3][None] @ R).reshape(-1, 9)
    arr[:, TRANS] = arr[:, TRANS] @ T[:3, :3].T + T[:3, 3]
    return arr


def generate_views(n: int = NUM_VIEWS) -> np.ndarray:
    """``n`` view directions on the unit sphere (GraspNet's Fibonacci lattice), shape (n, 3).

    The approach direction of view i is ``-views[i]``.
    """
    phi = (np.sqrt(5.0) - 1.0) / 2.0
    i = np.arange(n, dtype=np.float64)
    z = (2.0 * i + 1.0) / n - 1.0
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    return np.stack([r * np.cos(2 * np.pi * i * phi), r * np.sin(2 * np.pi * i * phi), z], axis=1)


def rotation_from_approach(approach: np.ndarray, angle: np.ndarray | float = 0.0) -> np.ndarray:
    """Grasp rotation(s) from approach vector(s) and in-plane angle(s) (GraspNet rule).

    x = approach; y = normalize(-a_y, a_x, 0) (fallback (0, 1, 0)); z = x cross y;
    R = [x y z] @ Rx(angle). Accepts (3,) or (N, 3) approaches; returns (3, 3) or (N, 3, 3).
    """
    a = np.asarray(approach, dtype=np.float64)
    single = a.ndim == 1
    a = np.atleast_2d(a)
    x = a / np.linalg.norm(a, axis=1, keepdims=True)
    y = np.stack([-x[:, 1], x[:, 0], np.zeros(len(x))], axis=1)
    ny = np.linalg.norm(y, axis=1)
    degenerate = ny < 1e-9
    y[degenerate] = (0.0, 1.0, 0.0)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    z = np.cross(x, y)
    R0 = np.stack([x, y, z], axis=2)
    t = np.broadcast_to(np.asarray(angle, dtype=np.float64), (len(x),))
    c, s = np.cos(t), np.sin(t)
    Rx = np.zeros((len(x), 3, 3))
    Rx[:, 0, 0] = 1.0
    Rx[:, 1, 1], Rx[:, 1, 2] = c, -s
    Rx[:, 2, 1], Rx[:, 2, 2] = s, c
    R = R0 @ Rx
    return R[0] if single else R


def width_class(width_m: np.ndarray | float) -> np.ndarray:
    """Scale class of grasp widths: 0 = small (< 0.04 m), 1 = medium (< 0.07 m), 2 = large."""
    w = np.asarray(width_m)
    return np.where(w < 0.04, 0, np.where(w < 0.07, 1, 2))


def save_grasps(path, grasps: np.ndarray) -> None:
    """Write an N x 17 array as a GraspNet ``.npy`` file (float32, as graspnetAPI does)."""
    arr = validate_grasp_array(grasps)
    np.save(path, arr.astype(np.float32))


def load_grasps(path) -> np.ndarray:
    """Read and validate a GraspNet ``.npy`` grasp file; raises GraspFormatError on bad content."""
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise GraspFormatError(f"cannot read grasp file {path}: {exc}") from exc
    return validate_grasp_array(arr, rotation_tol=1e-2)

"""Realism factors: what a real grasp cell has that the simulated one leaves out, as parameters.

Five factor families, each a frozen dataclass whose field names carry their units, gathered in a
:class:`RealismConfig` with a ``level`` that scales every one of them (0: off, 1: the values as
given), and three named profiles (:data:`PROFILES`):

- ``ideal``: every factor off. The cell is exactly the cell without this module: nothing is
  drawn, no simulator setting is touched, the same seed gives bit-identical attempts.
- ``realistic``: typical values of a real cell, cited in ``docs/guide/realism.md``.
- ``harsh``: the high end of each cited range (for friction, the low end).

The families:

1. :class:`CameraCalibration`: eye-to-hand extrinsic calibration error. The detector gets the
   nominal camera pose; the world is rendered from that pose moved by a per-trial rigid offset
   (per-axis translation std in mm, per-axis rotation-vector std in degrees, in the camera frame,
   about the optical centre).
2. :class:`StereoDepth`: block-matching stereo on small and thin parts. An image operation on
   the rendered depth before the per-pixel noise model (:func:`sbgrasp.sim.noise.stereo_matching`):
   disparity is the majority (median) of a matching window, so structures narrower than about
   half the window are lost into the background and depth corners are rounded; depth is
   interpolated across a band at depth edges (flying pixels); optionally the D435 noise model's
   subpixel error is raised. Deterministic (no draws).
3. :class:`ExecutionError`: the tool-centre point misses the commanded grasp pose by a seeded
   offset per attempt (per-axis std in mm and degrees, in the grasp frame about the grasp point),
   on top of the arm's own tracking.
4. :class:`ObjectProperties`: per-object friction by material class (:func:`material_class`),
   mass and centre-of-mass spread, drawn per trial and object.
5. :class:`GripperPads`: finger-pad friction and contact compliance (stiffness, damping).

Random draws come from dedicated streams of the trial (scene) seed:
``SeedSequence([seed, REALISM_STREAM, factor, ...])`` (:func:`realism_seed_sequence`), one per
factor (and per object, per attempt), apart from every other stream of the cell (scene build
``[seed]``, isolated choice ``[seed, 1]``, IK ``[seed, 2, a]``, depth noise ``[seed, 3, k]``). A
seed therefore fixes the perturbation whatever detector runs, whatever the other factors are, and
at every level: draws are unit variates scaled by the level, so sweeps over a level are paired.

This module is numpy-only (no simulator import); the functions that apply a draw take the
:class:`~sbgrasp.sim.world.World` (or cell) they act on.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: the first key after the seed of every realism stream (this issue's number, unused elsewhere)
REALISM_STREAM = 29
#: the factor keys of the realism streams (their index is the stream's third key)
FACTOR_STREAMS = ("camera", "execution", "objects", "gripper")
FAMILIES = ("camera", "stereo", "execution", "objects", "gripper")
PROFILE_NAMES = ("ideal", "realistic", "harsh")
#: material classes of :class:`ObjectProperties` (``default``: an object of no known class)
MATERIALS = ("metal", "glossy_plastic", "cardboard", "rubber_foam", "wood", "default")


class RealismError(ValueError):
    """A realism profile name or value is not valid (the message names the field and its units)."""


# --------------------------------------------------------------------------- helpers


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))


def _check_non_negative(obj, name: str, what: str) -> None:
    v = getattr(obj, name)
    if not _is_number(v) or v < 0:
        raise RealismError(f"realism.{obj._family}.{name} must be a number >= 0 ({what}), got {v!r}")
    object.__setattr__(obj, name, float(v))


def _check_range(obj, name: str, what: str, lo_min: float = 0.0, hi_max: float = 3.0) -> None:
    """A (low, high) pair or None."""
    v = getattr(obj, name)
    if v is None:
        return
    if (isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)) or len(v) != 2
            or not all(_is_number(x) for x in v)):
        raise RealismError(f"realism.{obj._family}.{name} must be [low, high] ({what}) or null, got {v!r}")
    lo, hi = float(v[0]), float(v[1])
    if not (lo_min < lo <= hi <= hi_max):
        raise RealismError(f"realism.{obj._family}.{name} must be [low, high] with {lo_min:g} < low <= high "
                           f"<= {hi_max:g} ({what}), got [{lo:g}, {hi:g}]")
    object.__setattr__(obj, name, (lo, hi))


def rotation_from_vector(rotvec) -> np.ndarray:
    """3x3 rotation of a rotation vector (axis times angle, radians; Rodrigues)."""
    r = np.asarray(rotvec, dtype=np.float64).reshape(3)
    theta = float(np.linalg.norm(r))
    if theta < 1e-15:
        return np.eye(3)
    k = r / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


def rigid_offset(translation_m, rotvec_rad) -> np.ndarray:
    """4x4 transform of a translation (m) and a rotation vector (rad)."""
    T = np.eye(4)
    T[:3, :3] = rotation_from_vector(rotvec_rad)
    T[:3, 3] = np.asarray(translation_m, dtype=np.float64).reshape(3)
    return T


def rotation_angle_deg(T: np.ndarray) -> float:
    """The rotation angle of a 4x4 (or 3x3) transform, degrees."""
    R = np.asarray(T, dtype=np.float64)[:3, :3]
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def realism_seed_sequence(seed: int, factor: str, *keys: int) -> np.random.SeedSequence:
    """The dedicated stream of one factor of trial ``seed``: ``SeedSequence([seed, 29, f, *keys])``
    (``f`` the factor's index in :data:`FACTOR_STREAMS`; ``keys``: the attempt, the object)."""
    return np.random.SeedSequence([int(seed), REALISM_STREAM, FACTOR_STREAMS.index(factor), *(int(k) for k in keys)])


def _rng(seed: int, factor: str, *keys: int) -> np.random.Generator:
    return np.random.default_rng(realism_seed_sequence(seed, factor, *keys))


# --------------------------------------------------------------------------- the factor families


@dataclass(frozen=True)
class _PoseErrorStd:
    """A seeded pose error: per-axis standard deviations of its translation (millimetres) and of its
    rotation vector (degrees); what the frames are is the subclass's. Off when both are 0."""

    translation_std_mm: float = 0.0
    rotation_std_deg: float = 0.0

    def __post_init__(self):
        _check_non_negative(self, "translation_std_mm", "millimetres, per-axis standard deviation")
        _check_non_negative(self, "rotation_std_deg", "degrees, per-axis standard deviation")

    @property
    def active(self) -> bool:
        return self.translation_std_mm > 0 or self.rotation_std_deg > 0


@dataclass(frozen=True)
class CameraCalibration(_PoseErrorStd):
    """Eye-to-hand extrinsic calibration error, drawn once per trial.

    translation_std_mm: per-axis standard deviation of the camera position error (millimetres,
    camera frame; the mean error norm is about 1.6 times it); rotation_std_deg: per-axis standard
    deviation of the rotation-vector error (degrees, about the optical centre; at 0.6 m, 0.2 deg
    moves the image of the table by about 2 mm). The detector gets the nominal pose, the world is
    rendered from ``T_nominal @ offset``.
    """

    _family = "camera"


@dataclass(frozen=True)
class StereoDepth:
    """Block-matching stereo of small and thin parts (deterministic; an image operation on the
    rendered depth, before the per-pixel noise model).

    window_px: side of the matching window in the depth sensor's own pixels (0: off), converted
    to the rendered image by ``fx / stereo_focal_px`` and rounded to an odd number of pixels;
    stereo_focal_px: the sensor's focal length in those pixels (424 px: the D435 at 848 x 480);
    flying_pixel_px: half-width of the band at depth edges (sensor pixels) where depth is
    interpolated between the two sides (0: none); subpixel_px: the stereo subpixel RMS error
    that replaces the ``d435`` noise model's ``subpixel_px`` (None: the model's own, 0.08 px;
    other noise models are left alone).
    """

    window_px: float = 0.0
    stereo_focal_px: float = 424.0
    flying_pixel_px: float = 0.0
    subpixel_px: float | None = None
    edge_threshold_rel: float = 0.02
    edge_threshold_m: float = 0.005
    _family = "stereo"

    def __post_init__(self):
        _check_non_negative(self, "window_px", "pixels of the depth sensor")
        _check_non_negative(self, "flying_pixel_px", "pixels of the depth sensor")
        _check_non_negative(self, "edge_threshold_rel", "fraction of the depth")
        _check_non_negative(self, "edge_threshold_m", "metres")
        if not _is_number(self.stereo_focal_px) or self.stereo_focal_px <= 0:
            raise RealismError(f"realism.stereo.stereo_focal_px must be a number > 0 (pixels), "
                               f"got {self.stereo_focal_px!r}")
        object.__setattr__(self, "stereo_focal_px", float(self.stereo_focal_px))
        if self.subpixel_px is not None:
            _check_non_negative(self, "subpixel_px", "pixels of disparity, RMS")

    @property
    def active(self) -> bool:
        return self.window_px > 0 or self.flying_pixel_px > 0 or self.subpixel_px is not None


@dataclass(frozen=True)
class ExecutionError(_PoseErrorStd):
    """The TCP misses the commanded grasp pose by a seeded offset per attempt.

    translation_std_mm: per-axis standard deviation of the position offset (millimetres, grasp
    frame: approach, closing, normal); rotation_std_deg: per-axis standard deviation of the
    rotation-vector offset (degrees, about the grasp point).
    """

    _family = "execution"


@dataclass(frozen=True)
class ObjectProperties:
    """Object friction by material, mass and centre-of-mass spread, drawn per trial and object.

    friction_<material>: [low, high] of the object's friction coefficient against a clean rubber
    pad (dimensionless, drawn uniformly; None: the object keeps its built value, 0.8 for most).
    PyBullet multiplies the two bodies' coefficients, so against the pads (1.0) the pair has this
    coefficient, against the table (0.6) 0.6 times it. mass_rel_std: relative standard deviation
    of the mass (0.05 = 5 %; inertia scaled alike); com_offset_rel_std: per-axis standard deviation
    of the centre-of-mass shift as a fraction of the object's bounding-box extent on that axis
    (clipped to +-0.25 of it).
    """

    friction_metal: tuple | None = None
    friction_glossy_plastic: tuple | None = None
    friction_cardboard: tuple | None = None
    friction_rubber_foam: tuple | None = None
    friction_wood: tuple | None = None
    friction_default: tuple | None = None
    mass_rel_std: float = 0.0
    com_offset_rel_std: float = 0.0
    _family = "objects"

    def __post_init__(self):
        for m in MATERIALS:
            _check_range(self, f"friction_{m}", "friction coefficient against a rubber pad", 0.0, 3.0)
        _check_non_negative(self, "mass_rel_std", "fraction of the mass, standard deviation")
        _check_non_negative(self, "com_offset_rel_std", "fraction of the bounding-box extent, per-axis "
                                                        "standard deviation")

    def friction_range(self, material: str) -> tuple | None:
        return getattr(self, f"friction_{material}")

    @property
    def active(self) -> bool:
        return (any(self.friction_range(m) is not None for m in MATERIALS) or self.mass_rel_std > 0
                or self.com_offset_rel_std > 0)


@dataclass(frozen=True)
class GripperPads:
    """Finger-pad friction and contact compliance, drawn per trial.

    pad_friction: [low, high] of the pads' friction coefficient relative to the clean rubber pad
    the object coefficients refer to (dimensionless, drawn uniformly; None: the built 1.0);
    pad_stiffness_n_per_m: contact stiffness of the pads (newtons per metre; 0: rigid contacts,
    PyBullet's default); pad_damping_n_s_per_m: contact damping (newton-seconds per metre; used
    with a stiffness).
    """

    pad_friction: tuple | None = None
    pad_stiffness_n_per_m: float = 0.0
    pad_damping_n_s_per_m: float = 0.0
    _family = "gripper"

    def __post_init__(self):
        _check_range(self, "pad_friction", "friction coefficient relative to a clean rubber pad", 0.0, 3.0)
        _check_non_negative(self, "pad_stiffness_n_per_m", "newtons per metre")
        _check_non_negative(self, "pad_damping_n_s_per_m", "newton-seconds per metre")
        if self.pad_damping_n_s_per_m > 0 and self.pad_stiffness_n_per_m <= 0:
            raise RealismError("realism.gripper.pad_damping_n_s_per_m needs pad_stiffness_n_per_m > 0 "
                               "(newtons per metre): PyBullet sets contact damping with a stiffness")

    @property
    def active(self) -> bool:
        return self.pad_friction is not None or self.pad_stiffness_n_per_m > 0


_FAMILY_TYPES = {"camera": CameraCalibration, "stereo": StereoDepth, "execution": ExecutionError,
                 "objects": ObjectProperties, "gripper": GripperPads}


def _family_fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


@dataclass(frozen=True)
class RealismConfig:
    """Every realism factor of a cell (:mod:`sbgrasp.sim.realism`); saved with every result.

    profile: the profile the values come from ("ideal", "realistic", "harsh", "custom", or a
    profile name followed by " (modified)"); level: scales every factor (0: off; 1: the values
    as given; see :func:`effective`); camera / stereo / execution / objects / gripper: the factor
    families. The default is the ``ideal`` profile.
    """

    profile: str = "ideal"
    level: float = 1.0
    camera: CameraCalibration = field(default_factory=CameraCalibration)
    stereo: StereoDepth = field(default_factory=StereoDepth)
    execution: ExecutionError = field(default_factory=ExecutionError)
    objects: ObjectProperties = field(default_factory=ObjectProperties)
    gripper: GripperPads = field(default_factory=GripperPads)

    def __post_init__(self):
        if not isinstance(self.profile, str) or not self.profile:
            raise RealismError(f"realism.profile must be a non-empty string, got {self.profile!r}")
        if not _is_number(self.level) or self.level < 0:
            raise RealismError(f"realism.level must be a number >= 0 (0: every factor off, 1: the values as "
                               f"given), got {self.level!r}")
        object.__setattr__(self, "level", float(self.level))
        for name, cls in _FAMILY_TYPES.items():
            v = getattr(self, name)
            if isinstance(v, dict):
                object.__setattr__(self, name, _family_from_dict(name, v))
            elif not isinstance(v, cls):
                raise RealismError(f"realism.{name} must be an object (setting name -> value), got {v!r}")

    def family_active(self, name: str) -> bool:
        """Whether family ``name`` changes anything (its values are on and the level is > 0)."""
        return self.level > 0 and getattr(self, name).active

    @property
    def active(self) -> bool:
        """Whether any factor changes anything (False: the cell is exactly the ideal one)."""
        return any(self.family_active(n) for n in FAMILIES)

    def only(self, *families: str) -> "RealismConfig":
        """A copy with every family but ``families`` off (for one-factor sweeps)."""
        for n in families:
            if n not in FAMILIES:
                raise RealismError(f"unknown realism factor {n!r}; the factors are {', '.join(FAMILIES)}")
        kw = {n: getattr(self, n) if n in families else _FAMILY_TYPES[n]() for n in FAMILIES}
        return dataclasses.replace(self, profile=f"{self.profile} ({'+'.join(families) or 'none'} only)", **kw)

    def with_level(self, level: float) -> "RealismConfig":
        return dataclasses.replace(self, level=level)

    def to_dict(self) -> dict:
        out = {"profile": self.profile, "level": self.level}
        for n in FAMILIES:
            d = {}
            for k in _family_fields(_FAMILY_TYPES[n]):
                v = getattr(getattr(self, n), k)
                d[k] = list(v) if isinstance(v, tuple) else v
            out[n] = d
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "RealismConfig":
        """From :meth:`to_dict` output (missing keys take the ideal defaults)."""
        if not isinstance(data, dict):
            raise RealismError(f"realism must be an object, got {data!r}")
        unknown = sorted(str(k) for k in data if k not in ("profile", "level", *FAMILIES))
        if unknown:
            raise RealismError(f"unknown realism setting(s) {', '.join(unknown)}; known: profile, level, "
                               f"{', '.join(FAMILIES)}")
        kw = {k: data[k] for k in ("profile", "level") if k in data}
        for n in FAMILIES:
            if n in data:
                kw[n] = _family_from_dict(n, data[n])
        return cls(**kw)


def _family_from_dict(name: str, d) -> object:
    cls = _FAMILY_TYPES[name]
    if not isinstance(d, dict):
        raise RealismError(f"realism.{name} must be an object (setting name -> value), got {d!r}")
    known = _family_fields(cls)
    unknown = sorted(str(k) for k in d if k not in known)
    if unknown:
        raise RealismError(f"realism.{name}: unknown setting(s) {', '.join(unknown)}; known: {', '.join(known)}")
    try:
        return cls(**d)
    except TypeError as exc:  # pragma: no cover - the keys are checked above
        raise RealismError(f"realism.{name}: {exc}") from exc


# --------------------------------------------------------------------------- profiles

#: values fixed before any detector ran on them (docs/guide/realism.md gives the source of each);
#: never tune them to a success rate
REALISTIC = RealismConfig(
    profile="realistic",
    camera=CameraCalibration(translation_std_mm=1.0, rotation_std_deg=0.2),
    stereo=StereoDepth(window_px=7.0, flying_pixel_px=1.0),
    execution=ExecutionError(translation_std_mm=1.0, rotation_std_deg=0.3),
    objects=ObjectProperties(
        friction_metal=(0.3, 0.6), friction_glossy_plastic=(0.3, 0.6), friction_cardboard=(0.5, 0.8),
        friction_rubber_foam=(0.9, 1.2), friction_wood=(0.5, 0.8), friction_default=(0.5, 0.9),
        mass_rel_std=0.05, com_offset_rel_std=0.03),
    gripper=GripperPads(pad_friction=(0.85, 1.0), pad_stiffness_n_per_m=1.0e5, pad_damping_n_s_per_m=200.0),
)
HARSH = RealismConfig(
    profile="harsh",
    camera=CameraCalibration(translation_std_mm=3.0, rotation_std_deg=0.6),
    stereo=StereoDepth(window_px=14.0, flying_pixel_px=2.0, subpixel_px=0.21),
    execution=ExecutionError(translation_std_mm=2.0, rotation_std_deg=0.8),
    objects=ObjectProperties(
        friction_metal=(0.2, 0.4), friction_glossy_plastic=(0.25, 0.45), friction_cardboard=(0.4, 0.6),
        friction_rubber_foam=(0.8, 1.0), friction_wood=(0.4, 0.6), friction_default=(0.4, 0.6),
        mass_rel_std=0.15, com_offset_rel_std=0.08),
    gripper=GripperPads(pad_friction=(0.6, 0.8), pad_stiffness_n_per_m=3.0e4, pad_damping_n_s_per_m=110.0),
)
PROFILES: dict[str, RealismConfig] = {"ideal": RealismConfig(), "realistic": REALISTIC, "harsh": HARSH}


def profile(name: str) -> RealismConfig:
    """The named profile; :class:`RealismError` listing the choices for an unknown name."""
    if name not in PROFILES:
        raise RealismError(f"unknown realism profile {name!r}; choose from {', '.join(PROFILE_NAMES)} "
                           "(or give an object: {\"profile\": NAME, \"level\": L, \"camera\": {...}, ...})")
    return PROFILES[name]


def resolve_realism(spec) -> RealismConfig:
    """A protocol's ``realism`` field as a :class:`RealismConfig`.

    ``spec``: a profile name (``"ideal"``, ``"realistic"``, ``"harsh"``), a RealismConfig, or an
    object ``{"profile": NAME (default "ideal"), "level": L, FAMILY: {setting: value}, ...}`` whose
    settings override the profile's. Errors name the field and its units.
    """
    if spec is None:
        return PROFILES["ideal"]
    if isinstance(spec, RealismConfig):
        return spec
    if isinstance(spec, str):
        return profile(spec)
    if not isinstance(spec, dict):
        raise RealismError(f"realism must be a profile name ({', '.join(PROFILE_NAMES)}) or an object, "
                           f"got {spec!r}")
    unknown = sorted(str(k) for k in spec if k not in ("profile", "level", *FAMILIES))
    if unknown:
        raise RealismError(f"unknown realism setting(s) {', '.join(unknown)}; known: profile, level, "
                           f"{', '.join(FAMILIES)}")
    name = spec.get("profile", "ideal")
    if not isinstance(name, str):
        raise RealismError(f"realism.profile must be a profile name ({', '.join(PROFILE_NAMES)}), got {name!r}")
    base = profile(name)
    kw: dict = {}
    modified = False
    for n in FAMILIES:
        if n not in spec:
            continue
        over = spec[n]
        if not isinstance(over, dict):
            raise RealismError(f"realism.{n} must be an object (setting name -> value), got {over!r}")
        if over:
            modified = True
        merged = {**{k: getattr(getattr(base, n), k) for k in _family_fields(_FAMILY_TYPES[n])}, **over}
        kw[n] = _family_from_dict(n, merged)
    if "level" in spec:
        kw["level"] = spec["level"]
    return dataclasses.replace(base, profile=f"{name} (modified)" if modified else name, **kw)


# --------------------------------------------------------------------------- materials

#: the material class of each family of the shipped library (YCB objects); the surface a
#: parallel-jaw grasp most often meets decides (a screwdriver's handle, a hammer's steel head)
FAMILY_MATERIAL = {
    "adjustable_wrench": "metal", "fork": "metal", "knife": "metal", "spoon": "metal", "key": "metal",
    "padlock": "metal", "hammer": "metal", "scissors": "metal", "master_chef_can": "metal",
    "potted_meat_can": "metal", "tomato_soup_can": "metal", "tuna_fish_can": "metal",
    "flat_screwdriver": "glossy_plastic", "phillips_screwdriver": "glossy_plastic", "apple": "glossy_plastic",
    "banana": "glossy_plastic", "bleach_cleanser": "glossy_plastic", "bowl": "glossy_plastic",
    "cup": "glossy_plastic", "dice": "glossy_plastic", "golf_ball": "glossy_plastic",
    "large_clamp": "glossy_plastic", "medium_clamp": "glossy_plastic", "large_marker": "glossy_plastic",
    "small_marker": "glossy_plastic", "lego_duplo": "glossy_plastic", "mug": "glossy_plastic",
    "mustard_bottle": "glossy_plastic", "pitcher_base": "glossy_plastic", "plastic_bolt": "glossy_plastic",
    "plastic_nut": "glossy_plastic", "power_drill": "glossy_plastic", "rubiks_cube": "glossy_plastic",
    "spatula": "glossy_plastic", "windex_bottle": "glossy_plastic",
    "cracker_box": "cardboard", "gelatin_box": "cardboard", "pudding_box": "cardboard", "sugar_box": "cardboard",
    "foam_brick": "rubber_foam", "sponge": "rubber_foam", "tennis_ball": "rubber_foam",
    "wood_block": "wood",
}
#: words of a family or YCB name that name a material (objects of families not listed above)
_MATERIAL_WORDS = (
    ("metal", ("can", "wrench", "fork", "knife", "spoon", "key", "lock", "hammer", "scissor", "metal", "steel",
               "alumin", "nail", "bolt_steel", "screw")),
    ("cardboard", ("box", "carton", "cardboard", "paper")),
    ("rubber_foam", ("foam", "sponge", "rubber", "ball_tennis", "tennis")),
    ("wood", ("wood", "block")),
    ("glossy_plastic", ("plastic", "bottle", "cup", "mug", "marker", "lego", "clamp", "bowl", "drill", "nut",
                        "bolt", "dice")),
)


def material_class(family: str, ycb_name: str = "") -> str:
    """The material class (:data:`MATERIALS`) of an object from its family or YCB name: the
    family table first, then words of the names, else ``"default"``."""
    fam = str(family or "").lower()
    if fam in FAMILY_MATERIAL:
        return FAMILY_MATERIAL[fam]
    ycb = str(ycb_name or "").lower()
    stripped = re.sub(r"^\d+(-[a-z])?_", "", ycb)  # "042_adjustable_wrench" -> "adjustable_wrench"
    if stripped in FAMILY_MATERIAL:
        return FAMILY_MATERIAL[stripped]
    words = f"{fam} {ycb}"
    for material, keys in _MATERIAL_WORDS:
        if any(k in words for k in keys):
            return material
    return "default"


# --------------------------------------------------------------------------- draws


def camera_offset(config: RealismConfig, seed: int) -> np.ndarray | None:
    """T_nominal_rendered (4x4, camera frame) of trial ``seed``; None when the factor is off."""
    if not config.family_active("camera"):
        return None
    c = config.camera
    z = _rng(seed, "camera").standard_normal(6)
    return rigid_offset(z[:3] * (c.translation_std_mm * 1e-3 * config.level),
                        z[3:] * math.radians(c.rotation_std_deg * config.level))


def execution_offset(config: RealismConfig, seed: int, attempt: int) -> np.ndarray | None:
    """T_commanded_executed (4x4, grasp frame) of executed attempt ``attempt`` of trial ``seed``;
    None when the factor is off."""
    if not config.family_active("execution"):
        return None
    e = config.execution
    z = _rng(seed, "execution", attempt).standard_normal(6)
    return rigid_offset(z[:3] * (e.translation_std_mm * 1e-3 * config.level),
                        z[3:] * math.radians(e.rotation_std_deg * config.level))


def executed_pose(T_commanded: np.ndarray, offset: np.ndarray | None) -> np.ndarray:
    """The pose the TCP reaches for a commanded grasp pose (world frame): ``T @ offset``."""
    T = np.asarray(T_commanded, dtype=np.float64)
    return T if offset is None else T @ offset


@dataclass(frozen=True)
class ObjectDraw:
    """What the object factor drew for one object: ``friction`` (None: as built), ``mass_scale``,
    ``com_offset_m`` (object frame, metres) and the ``material`` class it was drawn for."""

    material: str
    friction: float | None
    mass_scale: float
    com_offset_m: tuple

    @property
    def changes_com(self) -> bool:
        return any(abs(x) > 0 for x in self.com_offset_m)


def object_draw(config: RealismConfig, seed: int, name: str, family: str, ycb_name: str, built_friction: float,
                bbox_m) -> ObjectDraw | None:
    """The properties of object ``name`` in trial ``seed`` (None when the factor is off). The
    stream is keyed by the name (crc32), so an object's draw does not depend on the others."""
    if not config.family_active("objects"):
        return None
    o, level = config.objects, config.level
    rng = _rng(seed, "objects", zlib.crc32(str(name).encode("utf-8")))
    u = rng.random()                 # friction quantile
    zm = rng.standard_normal()       # mass
    zc = rng.standard_normal(3)      # centre of mass
    material = material_class(family, ycb_name)
    rng_f = o.friction_range(material)
    friction = None
    if rng_f is not None:
        drawn = rng_f[0] + u * (rng_f[1] - rng_f[0])
        friction = max(0.01, float(built_friction) + level * (drawn - float(built_friction)))
    mass_scale = max(0.2, 1.0 + level * o.mass_rel_std * float(zm))
    ext = np.asarray(bbox_m, dtype=np.float64).reshape(3)
    com = np.clip(level * o.com_offset_rel_std * zc, -0.25, 0.25) * ext
    return ObjectDraw(material, friction, float(mass_scale), tuple(float(x) for x in com))


@dataclass(frozen=True)
class PadDraw:
    """What the gripper factor drew for one trial: pad ``friction`` (None: as built), contact
    ``stiffness_n_per_m`` and ``damping_n_s_per_m`` (None: rigid contacts)."""

    friction: float | None
    stiffness_n_per_m: float | None
    damping_n_s_per_m: float | None


def pad_draw(config: RealismConfig, seed: int, built_friction: float = 1.0) -> PadDraw | None:
    """The pads of trial ``seed`` (None when the factor is off). Compliance scales with the level
    (stiffness / level, damping / sqrt(level): the damping ratio stays)."""
    if not config.family_active("gripper"):
        return None
    g, level = config.gripper, config.level
    u = _rng(seed, "gripper").random()
    friction = None
    if g.pad_friction is not None:
        drawn = g.pad_friction[0] + u * (g.pad_friction[1] - g.pad_friction[0])
        friction = max(0.01, built_friction + level * (drawn - built_friction))
    k = c = None
    if g.pad_stiffness_n_per_m > 0:
        k = g.pad_stiffness_n_per_m / level
        c = g.pad_damping_n_s_per_m / math.sqrt(level)
    return PadDraw(friction, k, c)


def stereo_parameters(config: RealismConfig, fx_px: float) -> dict | None:
    """Keyword arguments of :func:`sbgrasp.sim.noise.stereo_matching` for an image of focal length
    ``fx_px`` (None when the factor is off or its window and band round to nothing), and the
    subpixel override as ``subpixel_px`` (None: keep the noise model's)."""
    if not config.family_active("stereo"):
        return None
    s, level = config.stereo, config.level
    scale = float(fx_px) / s.stereo_focal_px
    window = int(2 * round((level * s.window_px * scale - 1.0) / 2.0) + 1) if s.window_px > 0 else 1
    band = int(round(level * s.flying_pixel_px * scale))
    sub = None
    if s.subpixel_px is not None:
        sub = D435_SUBPIXEL_PX + level * (s.subpixel_px - D435_SUBPIXEL_PX)
    return {"window_px": max(1, window), "flying_pixel_px": max(0, band), "subpixel_px": sub,
            "edge_threshold_rel": s.edge_threshold_rel, "edge_threshold_m": s.edge_threshold_m}


#: the ``d435`` noise model's default subpixel RMS error (sbgrasp.sim.noise.d435_noise)
D435_SUBPIXEL_PX = 0.08


# --------------------------------------------------------------------------- applying draws


@dataclass
class SceneRealism:
    """What the realism factors drew for the scene of one seed (:class:`~sbgrasp.sim.cell.Cell`
    keeps it as ``realism_state``): the camera offset, the pads, and per object body id its
    :class:`ObjectDraw` and the URDF it was loaded from (a copy with the centre of mass moved)."""

    seed: int
    camera_offset: np.ndarray | None = None
    pads: PadDraw | None = None
    objects: dict = field(default_factory=dict)      # body id -> ObjectDraw
    urdfs: dict = field(default_factory=dict)        # body id -> the URDF path it was loaded from


def apply_pads(world, robot_id: int, pad_links, draw: PadDraw | None) -> None:
    """Set the pads' friction and contact compliance (nothing when ``draw`` is None)."""
    if draw is None:
        return
    kw: dict = {}
    if draw.friction is not None:
        kw["lateralFriction"] = float(draw.friction)
    if draw.stiffness_n_per_m is not None:
        kw["contactStiffness"] = float(draw.stiffness_n_per_m)
        kw["contactDamping"] = float(draw.damping_n_s_per_m or 0.0)
    if kw:
        for link in pad_links:
            world.pb.changeDynamics(robot_id, link, **kw)


def apply_object(world, body: int, draw: ObjectDraw | None) -> None:
    """Set an object's friction and scale its mass and inertia (the centre of mass is moved by
    loading :func:`com_shifted_urdf`); nothing when ``draw`` is None."""
    if draw is None:
        return
    pb = world.pb
    if draw.friction is not None:
        pb.changeDynamics(body, -1, lateralFriction=float(draw.friction))
    if draw.mass_scale != 1.0:
        mass, _, inertia = pb.getDynamicsInfo(body, -1)[:3]
        floor = float(getattr(world.physics, "min_object_mass_kg", 0.0))
        new = max(mass * draw.mass_scale, floor) if mass > 0 else mass
        if mass > 0 and new != mass:
            k = new / mass
            pb.changeDynamics(body, -1, mass=new, localInertiaDiagonal=[k * float(v) for v in inertia])


_URDF_CACHE: dict = {}


def com_shifted_urdf(urdf_path, com_offset_m, cache_dir=None) -> Path:
    """A copy of an object's URDF whose base inertial origin is moved by ``com_offset_m`` (object
    frame, metres), mesh paths made absolute, in ``cache_dir`` (default: a per-process temporary
    folder); the same input gives the same file."""
    import hashlib
    import tempfile

    src = Path(urdf_path)
    text = src.read_text(encoding="utf-8")
    off = np.asarray(com_offset_m, dtype=np.float64).reshape(3)

    def absolute(m):
        name = m.group(2)
        p = Path(name)
        return f'{m.group(1)}"{p if p.is_absolute() else (src.parent / p).resolve()}"'

    text = re.sub(r'(filename=)"([^"]+)"', absolute, text)

    def shift(m):
        xyz = np.array([float(x) for x in m.group(2).split()]) + off
        return f'{m.group(1)}xyz="{" ".join(repr(float(x)) for x in xyz)}"'

    new, n = re.subn(r'(<inertial>\s*<origin\s+)xyz="([^"]+)"', shift, text, count=1)
    if n == 0:  # no inertial origin: give it one
        new = re.sub(r"<inertial>", '<inertial>\n      <origin xyz="%s" rpy="0 0 0"/>'
                     % " ".join(repr(float(x)) for x in off), text, count=1)
    key = hashlib.sha1(new.encode("utf-8")).hexdigest()[:16]
    if cache_dir is None:
        cache_dir = _URDF_CACHE.get("dir")
        if cache_dir is None:
            import atexit
            import shutil

            cache_dir = _URDF_CACHE["dir"] = Path(tempfile.mkdtemp(prefix="sbgrasp_realism_"))
            atexit.register(shutil.rmtree, cache_dir, True)
    out = Path(cache_dir) / f"{src.parent.name}_{key}.urdf"
    if not out.exists():
        out.write_text(new, encoding="utf-8")
    return out

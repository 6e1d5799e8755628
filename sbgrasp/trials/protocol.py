"""Trial protocols: which scenes, which seeds, which settings — the same for every detector.

A protocol is a JSON file (see ``benchmarks/protocols/``). The seed of trial i
derives from the protocol seed and i alone (:func:`trial_seed`), so every
detector sees identical scenes, whatever the worker count or backend.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

KINDS = ("isolated", "clutter")


class ProtocolError(ValueError):
    """A protocol file is missing, malformed or inconsistent."""


@dataclass(frozen=True)
class Protocol:
    """A trial protocol.

    kind: "isolated" or "clutter"; seed: protocol seed; objects: object names (isolated:
    the objects tried, default the canonical GSS set; clutter: the pool, default GSS + GDS);
    poses_per_object: resting poses per object (isolated); attempts_per_trial: attempts per
    isolated trial; scenes: clutter scenes; num_objects: (min, max) per scene; max_attempts:
    per scene; layout: "pile" | "packed"; noise: depth noise model; camera / physics /
    gripper / attempt: overrides of the cell's settings (field name -> value);
    select: "top" (execute the best grasp) or "top_reachable" (the best grasp the arm can reach,
    from the first ``max_candidates``).
    Clutter rules: skip_repeated_failures: drop candidates within ``repeat_distance_m`` (grasp
    centre, metres) and ``repeat_angle_deg`` (hand rotation) of a grasp that already failed on the
    same scene state (the state changes when an object is removed or moved by more than
    ``repeat_distance_m``); max_consecutive_failures: end a scene after that many failed attempts
    in a row (VGN's rule is 2; None: only ``max_attempts`` ends it).
    """

    name: str
    kind: str
    seed: int = 2022
    objects: tuple[str, ...] | None = None
    poses_per_object: int = 3
    attempts_per_trial: int = 1
    scenes: int = 10
    num_objects: tuple[int, int] = (5, 6)
    max_attempts: int = 8
    layout: str = "pile"
    noise: str = "d435"
    camera: dict = field(default_factory=dict)
    physics: dict = field(default_factory=dict)
    gripper: dict = field(default_factory=dict)
    attempt: dict = field(default_factory=dict)
    select: str = "top_reachable"
    max_candidates: int = 10
    skip_repeated_failures: bool = False
    repeat_distance_m: float = 0.01
    repeat_angle_deg: float = 15.0
    max_consecutive_failures: int | None = None
    description: str = ""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ProtocolError(f"protocol kind must be one of {KINDS}, got {self.kind!r}")
        if self.select not in ("top", "top_reachable"):
            raise ProtocolError(f"select must be 'top' or 'top_reachable', got {self.select!r}")
        if self.objects is not None:
            object.__setattr__(self, "objects", tuple(self.objects))
        object.__setattr__(self, "num_objects", tuple(int(x) for x in self.num_objects))
        for name in ("poses_per_object", "attempts_per_trial", "scenes", "max_attempts", "max_candidates"):
            if int(getattr(self, name)) < 1:
                raise ProtocolError(f"{name} must be at least 1")
        if self.max_consecutive_failures is not None and int(self.max_consecutive_failures) < 1:
            raise ProtocolError("max_consecutive_failures must be at least 1 (or null)")
        if not (self.repeat_distance_m > 0 and 0 < self.repeat_angle_deg <= 180):
            raise ProtocolError("repeat_distance_m must be > 0 and repeat_angle_deg in (0, 180]")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["objects"] = list(self.objects) if self.objects is not None else None
        d["num_objects"] = list(self.num_objects)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Protocol":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ProtocolError(f"unknown protocol field(s): {', '.join(unknown)}")
        try:
            return cls(**d)
        except TypeError as exc:
            raise ProtocolError(f"bad protocol: {exc}") from exc

    @classmethod
    def load(cls, path: str | Path) -> "Protocol":
        path = Path(path)
        if not path.is_file():
            raise ProtocolError(f"protocol file not found: {path}")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ProtocolError(f"protocol file {path} is not valid JSON: {exc}") from exc
        return cls.from_dict(data)

    def with_overrides(self, **kw) -> "Protocol":
        return dataclasses.replace(self, **{k: v for k, v in kw.items() if v is not None})


@dataclass(frozen=True)
class TrialSpec:
    """One trial: index, scene seed, and for isolated trials the object and its resting pose."""

    index: int
    seed: int
    kind: str
    object_name: str | None = None
    pose_index: int | None = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def trial_seed(protocol_seed: int, index: int) -> int:
    """Scene seed of trial ``index``: a function of the protocol seed and the index only."""
    return int(np.random.SeedSequence([int(protocol_seed), int(index)]).generate_state(1, np.uint32)[0])


def default_objects(protocol: Protocol, catalogue) -> tuple[str, ...]:
    if protocol.objects is not None:
        for n in protocol.objects:
            catalogue.get(n)  # unknown names fail here with a clear message
        return tuple(protocol.objects)
    classes = ("GSS",) if protocol.kind == "isolated" else ("GSS", "GDS")
    return tuple(sorted(i.name for i in catalogue.select(scale_classes=classes, canonical_only=True)))


def trial_list(protocol: Protocol, catalogue, limit: int | None = None) -> list[TrialSpec]:
    """Every trial of the protocol in a fixed order: for isolated protocols pose 0 of every object
    (sorted names), then pose 1 of every object, ... so that the first N trials cover N objects."""
    specs: list[TrialSpec] = []
    if protocol.kind == "isolated":
        names = sorted(default_objects(protocol, catalogue))
        i = 0
        for pose in range(protocol.poses_per_object):
            for name in names:
                specs.append(TrialSpec(i, trial_seed(protocol.seed, i), "isolated", name, pose))
                i += 1
    else:
        for i in range(protocol.scenes):
            specs.append(TrialSpec(i, trial_seed(protocol.seed, i), "clutter"))
    if limit is not None:
        specs = specs[: int(limit)]
    return specs


def builtin_protocol_dir() -> Path:
    """``benchmarks/protocols`` of the repository sbgrasp is installed from (editable install)."""
    return Path(__file__).resolve().parents[2] / "benchmarks" / "protocols"


def resolve_protocol(kind: str, path: str | Path | None = None) -> Protocol:
    """The protocol at ``path``, or the built-in one for ``kind`` (benchmarks/protocols/<kind>.json)."""
    if path is not None:
        proto = Protocol.load(path)
        if proto.kind != kind:
            raise ProtocolError(f"protocol {path} is of kind {proto.kind!r}, not {kind!r}")
        return proto
    candidate = builtin_protocol_dir() / f"{kind}.json"
    if candidate.is_file():
        return Protocol.load(candidate)
    return Protocol(name=kind, kind=kind)

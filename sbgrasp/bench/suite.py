"""Benchmark suites (``benchmarks/suites/<name>.json``): what to measure and the regression rules.

A suite lists quality entries (a protocol run with a detector: SR, and SCR for clutter),
AP entries (a detector scored with ``eval-ap`` on the test frames of the dataset preset
``ap_dataset``, generated once into the cache), and speed probes with their allowed
slow-down relative to the reference.

An entry's ``detector`` is any spec ``sbgrasp trials --detector`` takes, ``remote:HOST:PORT``
included (a detector served by ``sbgrasp serve-detector``, which must be running while the
suite runs); ``detector_kwargs`` then holds the client's options (``timeout_s``,
``send_privileged``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path


class SuiteError(ValueError):
    pass


@dataclass(frozen=True)
class QualityEntry:
    id: str
    protocol: str                 # a protocol name in benchmarks/protocols, or a path
    detector: str                 # any --detector spec, remote:HOST:PORT included
    trials: int | None = None     # isolated: first N trials
    scenes: int | None = None     # clutter: number of scenes
    detector_kwargs: dict = field(default_factory=dict)


@dataclass(frozen=True)
class APEntry:
    id: str
    detector: str                 # a registered name, NAME@WEIGHTS or remote:HOST:PORT (not privileged)
    detector_kwargs: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Suite:
    name: str
    description: str = ""
    quality: tuple[QualityEntry, ...] = ()
    probes: tuple[str, ...] = ()
    detector_probes: tuple[str, ...] = ()
    alpha: float = 0.05           # significance level of a quality regression
    speed_tolerance: float = 0.5  # a probe fails when its ratio exceeds reference ratio x (1 + tolerance)
    workers: int = 2
    ap: tuple[APEntry, ...] = ()
    ap_dataset: str = "ci"        # dataset preset (sbgrasp.data.presets) the AP entries are scored on

    @classmethod
    def from_dict(cls, d: dict) -> "Suite":
        try:
            q = tuple(QualityEntry(**e) for e in d.get("quality", []))
            return cls(name=d["name"], description=d.get("description", ""), quality=q,
                       probes=tuple(d.get("probes", [])), detector_probes=tuple(d.get("detector_probes", [])),
                       alpha=float(d.get("alpha", 0.05)), speed_tolerance=float(d.get("speed_tolerance", 0.5)),
                       workers=int(d.get("workers", 2)), ap=tuple(APEntry(**e) for e in d.get("ap", [])),
                       ap_dataset=str(d.get("ap_dataset", "ci")))
        except (KeyError, TypeError) as exc:
            raise SuiteError(f"malformed suite: {exc}") from exc


def suites_dir() -> Path:
    return Path(__file__).resolve().parents[2] / "benchmarks" / "suites"


def reference_dir() -> Path:
    return Path(__file__).resolve().parents[2] / "benchmarks" / "reference"


def load_suite(name_or_path: str) -> Suite:
    p = Path(name_or_path)
    if not p.is_file():
        p = suites_dir() / f"{name_or_path}.json"
    if not p.is_file():
        known = sorted(x.stem for x in suites_dir().glob("*.json"))
        raise SuiteError(f"unknown suite {name_or_path!r}; known: {', '.join(known)}")
    try:
        return Suite.from_dict(json.loads(p.read_text()))
    except json.JSONDecodeError as exc:
        raise SuiteError(f"suite file {p} is not valid JSON: {exc}") from exc

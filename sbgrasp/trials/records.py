"""The rows of a run directory, typed: :class:`AttemptRecord` (``attempts.jsonl``) and
:class:`TrialRecord` (``trials.jsonl``).

The trial runner builds them (:mod:`sbgrasp.trials.episode`, :mod:`sbgrasp.trials.runner`),
the results writer (:class:`sbgrasp.trials.results.ResultsWriter`) checks every row against
them before it writes (an unknown key, a missing required key, an unknown outcome or status is
a ValueError), and :meth:`to_dict` gives the JSON row: the same keys as runs written before these
types existed, so old runs read as they did. Optional fields (``None`` here) are left out of
the row; :data:`ATTEMPT_REQUIRED` / :data:`TRIAL_REQUIRED` are the keys every row has (what the
loader needs). Numpy-free and simulator-free, like the rest of reading results.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

ATTEMPT_REQUIRED = ("trial", "seed", "kind", "attempt", "outcome", "success")
TRIAL_REQUIRED = ("trial", "seed", "kind", "status")


class _Unset:
    """The value of an optional field that the row leaves out (None is written as null)."""

    _instance = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "UNSET"

    def __reduce__(self):
        return (_Unset, ())


UNSET: Any = _Unset()


class _Record:
    """Shared: rows as dicts and back, with the key checks of the writer."""

    REQUIRED: ClassVar[tuple] = ()

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    def to_dict(self) -> dict:
        """The JSON row: every field that is set, in the schema's order."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not UNSET}

    @classmethod
    def check_keys(cls, row: dict, what: str) -> None:
        """ValueError for a key the schema does not know or a required key missing."""
        if not isinstance(row, dict):
            raise TypeError(f"{what} record must be a dict, got {type(row).__name__}")
        names = set(cls.field_names())
        unknown = sorted(str(k) for k in row if k not in names)
        if unknown:
            raise ValueError(f"{what} record has unknown key(s) {', '.join(unknown)} "
                             f"(the schema is sbgrasp.trials.records.{cls.__name__})")
        missing = [k for k in cls.REQUIRED if k not in row]
        if missing:
            raise ValueError(f"{what} record is missing {', '.join(missing)}")

    @classmethod
    def from_dict(cls, row: dict):
        """The record of a row (keys checked; absent optional keys stay unset)."""
        cls.check_keys(row, cls.__name__)
        return cls(**row)


@dataclass
class AttemptRecord(_Record):
    """One grasp attempt (a row of ``attempts.jsonl``).

    ``grasp``: the executed grasp as a 17-float GraspNet row in ``grasp_frame`` ("world"), None
    for ``no_grasp``; ``target_object`` / ``scale_class``: the object aimed at (isolated: the
    trial's object; clutter: the object nearest the grasp point, or the lifted one);
    ``executed_grasp``: with the realism factor ``execution`` on, the grasp pose the arm went to
    (17 floats, world frame; ``grasp`` is the one commanded), absent otherwise;
    ``grasp_rank``: the chosen candidate's index in the detector's list; ``skipped_repeats``:
    candidates dropped as repeats of failed grasps; ``fallen``: objects that left the table;
    ``disturbance_m``: [name, metres] each object not lifted moved, ``objects_moved`` those that
    moved more than the protocol's repeat distance; ``timings_s``: wall-clock seconds per phase;
    ``sim_time_s``: simulated seconds, ``sim_phases_s`` the same per motion phase
    (:data:`sbgrasp.sim.attempt.SIM_PHASES`; absent in runs written before it); ``attribution*``:
    with ``--attribute-failures``, after a failed attempt, whether the physics oracle found a grasp
    that succeeds ("detector") or not ("cell"), its rehearsals and seconds. The runner's ``no_grasp`` rows have no ``grasp_frame``,
    ``fallen`` or disturbance fields.
    """

    REQUIRED: ClassVar[tuple] = ATTEMPT_REQUIRED

    trial: int
    seed: int
    kind: str
    attempt: int
    candidates: int = UNSET
    detector_stats: dict = UNSET
    skipped_repeats: int = UNSET
    target_object: str | None = UNSET
    scale_class: str | None = UNSET
    outcome: str = UNSET
    success: bool = UNSET
    lifted_object: str | None = UNSET
    grasp: list | None = UNSET
    grasp_frame: str = UNSET
    grasp_width_m: float | None = UNSET
    grasp_rank: int | None = UNSET
    executed_grasp: list = UNSET
    fallen: list = UNSET
    detail: str = UNSET
    max_disturbance_m: float = UNSET
    objects_moved: int = UNSET
    disturbance_m: list = UNSET
    timings_s: dict = UNSET
    sim_time_s: float = UNSET
    sim_phases_s: dict = UNSET
    attribution: str = UNSET
    attribution_rehearsals: int = UNSET
    attribution_s: float = UNSET


@dataclass
class TrialRecord(_Record):
    """One finished trial (a row of ``trials.jsonl``): status "done", or "error" with ``error`` (the
    message, its last 4000 characters), ``error_kind`` ("detector", "worker", "trial") and no attempts.

    ``objects``: the names placed (``objects_placed`` of them); ``removed``: lifted out, in order;
    ``end_reason``: why a done trial ended ("cleared", "max_attempts", "no_grasp",
    "consecutive_failures"); ``reset_s``: wall-clock seconds of the scene build, ``scene_sim_s`` its
    simulated seconds (objects dropped and settled; absent in runs written before it);
    ``scene_removed_while_settling``: objects the scene builder dropped before the first attempt;
    ``video`` (path or None), ``video_frames``, ``video_render_s``: the trial's video, when recorded;
    ``started_at``: when the trial started (epoch seconds; where a run's start-up ends);
    ``worker_pid``: the process that ran it.
    """

    REQUIRED: ClassVar[tuple] = TRIAL_REQUIRED

    trial: int
    seed: int
    kind: str
    status: str
    error: str | None = UNSET
    error_kind: str = UNSET
    retries: int = UNSET
    objects: list = UNSET
    objects_placed: int = UNSET
    removed: list = UNSET
    objects_removed: int = UNSET
    attempts: int = UNSET
    successes: int = UNSET
    end_reason: str = UNSET
    wall_s: float = UNSET
    reset_s: float = UNSET
    scene_sim_s: float = UNSET
    pose_index: int | None = UNSET
    object: str | None = UNSET
    scene_removed_while_settling: list = UNSET
    video: str | None = UNSET
    video_frames: int = UNSET
    video_render_s: float = UNSET
    started_at: float = UNSET   # wall-clock time the trial started (seconds since the epoch, time.time())
    worker_pid: int = UNSET     # the process that ran it (load balance across workers)

    @classmethod
    def error_row(cls, spec, message: str, retries: int, kind: str) -> "TrialRecord":
        """The row of a trial that ended in an error (``kind``: detector, worker or trial)."""
        return cls(trial=spec.index, seed=spec.seed, kind=spec.kind, status="error", error=message[-4000:],
                   error_kind=kind, retries=retries, objects=[], objects_placed=0, removed=[], objects_removed=0,
                   attempts=0, successes=0, wall_s=0.0, pose_index=spec.pose_index, object=spec.object_name)

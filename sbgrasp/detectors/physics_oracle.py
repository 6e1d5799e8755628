"""``physics-oracle``: a PRIVILEGED detector that tries candidate grasps in a mirror of the scene.

Candidates come from the geometric ``oracle`` (ground-truth surfaces) and the
``antipodal`` sampler (the depth cloud), interleaved by rank. Each is executed
in a mirror of the current simulation state (a second PyBullet client:
:mod:`sbgrasp.sim.rehearsal`; the real scene is never touched), in rank order.
The search stops at the first candidate that succeeds there cleanly (moving no
other object by more than ``disturbance_m``), or after ``max_rehearsals``. Its
success rate is the cell's ceiling: what perfect grasp choice reaches in this cell.

With ``perturbations`` > 0 (0 by default since issue 32; 2 before) a clean
success is first tried again under small perturbations (a shift along the
closing axis, a twist about the approach), the search stops only at a clean
candidate that survives all of them, and clean successes rank by how many they
survived. In the ideal cell a rehearsal runs the real attempt's own plan (the same
IK stream) from a copy of its state, so it predicts the real attempt and
perturbations mostly cost rehearsals: on the dev protocols the two perturbations
tripled the rehearsals of an easy attempt and changed no success rate
(docs/guide/detectors.md#the-physics-oracle-and-its-cost). They guard against what
the mirror does not copy: under a realism profile with execution error (the arm
goes elsewhere than the grasp, :mod:`sbgrasp.sim.realism`), pass ``perturbations=2``.

A success that moves another object by more than ``disturbance_m`` (in the
mirror: e.g. a small part resting on the lifted object comes along) ranks below
every clean success, is not perturbed (the budget goes to finding a clean one),
and among such successes the one that moves the others least ranks first.
Candidates that were not confirmed follow the confirmed ones with score 0 (an
attempt is still made when none was), so the oracle never ends a clutter scene
while a candidate is left.

The antipodal half of the candidates is computed only when the search goes past
the first (geometric) candidate: when that one decides the search, the grasps
returned are the geometric oracle's alone (the ones behind the first are never
rehearsed either way, and the first is the one executed unless the arm cannot
reach it).

``stop_at_first_success`` (failure attribution, :func:`attribution_oracle`): stop at
the first success of any kind, clean or not; attribution asks only whether one exists.

``last_stats`` records how many rehearsals ran, what they found and their wall-clock time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sbgrasp.detectors.antipodal import AntipodalDetector
from sbgrasp.detectors.base import DetectorInput
from sbgrasp.detectors.oracle import OracleDetector
from sbgrasp.grasp import GRASP_ARRAY_LEN


#: the score of a success that moves another object by more than ``disturbance_m``: below every clean
#: success (> 1/2) whatever ``perturbations``; 1/6 is the value it had with the two perturbations of the
#: oracle before issue 32, kept so that the grasps (score column included) of old and new runs compare
DISTURBING_SCORE = 1.0 / 6.0


def _rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def perturbed(row: np.ndarray, shift_m: float, twist_rad: float) -> np.ndarray:
    """The grasp ``row`` (17 floats) shifted ``shift_m`` along its closing axis (y) and twisted
    ``twist_rad`` about its approach axis (x), in whatever frame the row is in."""
    out = np.array(row, dtype=np.float64)
    R = out[4:13].reshape(3, 3)
    out[13:16] = out[13:16] + R[:, 1] * shift_m
    out[4:13] = (R @ _rot_x(twist_rad)).reshape(9)
    return out


def interleave(*ranked: np.ndarray) -> np.ndarray:
    """Rows of several score-sorted arrays, alternating by rank (first of each, second of each...)."""
    rows = []
    for k in range(max((len(a) for a in ranked), default=0)):
        rows.extend(a[k] for a in ranked if k < len(a))
    return np.stack(rows) if rows else np.zeros((0, GRASP_ARRAY_LEN))


@dataclass
class PhysicsOracleDetector:
    """Grasps confirmed by rehearsal in a mirror of the scene (privileged: marked in every result).

    max_rehearsals: rehearsals per detect call (perturbations included); perturbations: extra
    rehearsals of each clean success, at (+shift, +twist), (-shift, -twist), (+2 shift, +2 twist)...;
    shift_m / twist_rad: their size (metres, radians); disturbance_m: how far (metres) a success may
    move another object and still be clean; max_candidates: candidates kept (interleaved rows);
    stop_at_first_success: end the search at the first success, clean or not (attribution);
    antipodal_when_needed: compute the antipodal candidates only when the search goes past the first
    (False: always, as before issue 32; with ``perturbations=2`` that is the earlier oracle exactly).
    """

    name: str = "physics-oracle"
    seed: int = 0
    max_rehearsals: int = 12
    perturbations: int = 0
    shift_m: float = 0.004
    twist_rad: float = float(np.deg2rad(8.0))
    disturbance_m: float = 0.02
    max_candidates: int = 40
    stop_at_first_success: bool = False
    antipodal_when_needed: bool = True
    geometric: OracleDetector = field(default_factory=OracleDetector)
    antipodal: AntipodalDetector = field(default_factory=AntipodalDetector)
    privileged: bool = True
    rehearses: bool = True

    def __post_init__(self):
        self.last_stats: dict = {}

    def candidates(self, inp: DetectorInput) -> np.ndarray:
        """Geometric-oracle and antipodal grasps (camera frame), interleaved by rank."""
        self.geometric.seed = self.antipodal.seed = self.seed
        return interleave(self.geometric.detect(inp), self.antipodal.detect(inp))[: self.max_candidates]

    def score(self, clean: int, robust: int) -> float:
        """The score of a success: (2 + P + robust) / (2 + 2 P) when clean, in (1/2, 1] (1 when it
        survived all P = ``perturbations``), :data:`DISTURBING_SCORE` when it moved another object."""
        if not clean:
            return DISTURBING_SCORE
        p = self.perturbations
        return (2.0 + p + robust) / (2.0 * (1.0 + p))

    def detect(self, inp: DetectorInput) -> np.ndarray:
        if inp.probe is None or not inp.privileged:
            raise ValueError("the physics-oracle detector needs ground truth and a scene probe "
                             "(run it through the trial runner: sbgrasp trials ... --detector physics-oracle)")
        t0 = time.perf_counter()
        self.geometric.seed = self.antipodal.seed = self.seed
        geometric = self.geometric.detect(inp)[: self.max_candidates]
        cands = geometric[:1]
        complete = False  # whether cands holds the antipodal half too

        def complete_candidates() -> np.ndarray:
            # interleave puts geometric[0] first, so rows already rehearsed keep their positions
            return interleave(geometric, self.antipodal.detect(inp))[: self.max_candidates]

        if not len(cands) or not self.antipodal_when_needed:
            cands, complete = complete_candidates(), True
        signs = [1.0 if k % 2 == 0 else -1.0 for k in range(self.perturbations)]
        scale = [1.0 + k // 2 for k in range(self.perturbations)]
        confirmed: list[tuple[int, int, float, int]] = []  # (clean, robust count, disturbance m, index)
        tried = 0
        outcomes: list[str] = []
        i = 0
        while tried < self.max_rehearsals:
            if i >= len(cands):
                if complete:
                    break
                cands, complete = complete_candidates(), True
                continue
            row = cands[i]
            res = inp.probe.try_action(row)
            tried += 1
            outcomes.append(res.outcome)
            i += 1
            if not res.success:
                continue
            moved = float(res.max_disturbance_m or 0.0)
            clean = int(moved <= self.disturbance_m)
            if self.stop_at_first_success:
                confirmed.append((clean, 0, 0.0 if clean else moved, i - 1))
                break
            if not clean:  # a success that moves the others: no perturbations, look for a clean one
                confirmed.append((0, 0, moved, i - 1))
                continue
            robust = 0
            for sgn, sc in zip(signs, scale):
                if tried >= self.max_rehearsals:
                    break
                shifted = perturbed(row, sgn * sc * self.shift_m, sgn * sc * self.twist_rad)
                robust += inp.probe.try_action(shifted).success
                tried += 1
            confirmed.append((clean, robust, 0.0, i - 1))
            if robust == self.perturbations:
                break
        if not complete and len(geometric) > len(cands):  # the first candidate decided: the geometric ones
            cands = geometric
        # clean before disturbing, then more robust, then (disturbing ones) less disturbance, then rank
        ranked = sorted(confirmed, key=lambda c: (-c[0], -c[1], c[2], c[3]))
        order = [i for *_, i in ranked]
        chosen = set(order)
        rest = [i for i in range(len(cands)) if i not in chosen]
        out = cands[order + rest].copy() if len(cands) else cands
        for k, (clean, robust, _, _) in enumerate(ranked):
            out[k, 0] = self.score(clean, robust)
        out[len(order):, 0] = 0.0
        self.last_stats = {"candidates": int(len(cands)), "rehearsals": tried, "confirmed": len(order),
                           "clean": int(sum(c[0] for c in confirmed)),
                           "robust": int(max((c[1] for c in confirmed), default=-1)),
                           "antipodal": complete, "rehearsal_outcomes": outcomes,
                           "wall_s": time.perf_counter() - t0}
        return out


def attribution_oracle() -> PhysicsOracleDetector:
    """The physics oracle as failure attribution uses it: stop at the first grasp that succeeds in
    the mirror, clean or not (attribution asks only whether one exists), no perturbations, at most
    10 rehearsals per failed attempt."""
    return PhysicsOracleDetector(name="physics-oracle (attribution)", perturbations=0, max_rehearsals=10,
                                 stop_at_first_success=True)

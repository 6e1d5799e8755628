"""``physics-oracle``: a PRIVILEGED detector that tries candidate grasps in a mirror of the scene.

Candidates come from the geometric ``oracle`` (ground-truth surfaces) and the
``antipodal`` sampler (the depth cloud), interleaved by rank. Each is executed
in a mirror of the current simulation state (a second PyBullet client:
:mod:`sbgrasp.sim.rehearsal`; the real scene is never touched). A candidate
that succeeds there is tried again under small perturbations (a shift along
the closing axis, a twist about the approach), and the grasps are returned
ranked by how many of those also succeed, then by candidate rank. Its success
rate is the cell's ceiling: what perfect grasp choice reaches in this cell.

A success that moves another object by more than ``disturbance_m`` (in the
mirror: e.g. a small part resting on the lifted object comes along) ranks below
every clean success, is not perturbed (the budget goes to finding a clean one),
and among such successes the one that moves the others least ranks first. The search stops at the first clean candidate that survives
every perturbation, or after ``max_rehearsals``. Candidates that were not confirmed follow the
confirmed ones with score 0 (an attempt is still made when none was), so the
oracle never ends a clutter scene while a candidate is left.
``last_stats`` records how many rehearsals ran and their wall-clock time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sbgrasp.detectors.antipodal import AntipodalDetector
from sbgrasp.detectors.base import DetectorInput
from sbgrasp.detectors.oracle import OracleDetector
from sbgrasp.grasp import GRASP_ARRAY_LEN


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
    rehearsals of each grasp that succeeds, at (+shift, +twist), (-shift, -twist), ...;
    shift_m / twist_rad: their size (metres, radians).
    """

    name: str = "physics-oracle"
    seed: int = 0
    max_rehearsals: int = 12
    perturbations: int = 2
    shift_m: float = 0.004
    twist_rad: float = float(np.deg2rad(8.0))
    disturbance_m: float = 0.02
    max_candidates: int = 40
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

    def detect(self, inp: DetectorInput) -> np.ndarray:
        if inp.probe is None or not inp.privileged:
            raise ValueError("the physics-oracle detector needs ground truth and a scene probe "
                             "(run it through the trial runner: sbgrasp trials ... --detector physics-oracle)")
        t0 = time.perf_counter()
        cands = self.candidates(inp)
        signs = [1.0 if k % 2 == 0 else -1.0 for k in range(self.perturbations)]
        scale = [1.0 + k // 2 for k in range(self.perturbations)]
        confirmed: list[tuple[int, int, int]] = []  # (clean, robust count, candidate index)
        tried = 0
        outcomes: list[str] = []
        for i, row in enumerate(cands):
            if tried >= self.max_rehearsals:
                break
            res = inp.probe.try_action(row)
            tried += 1
            outcomes.append(res.outcome)
            if not res.success:
                continue
            moved = float(res.max_disturbance_m or 0.0)
            clean = int(moved <= self.disturbance_m)
            robust = 0
            if not clean:  # a success that moves the others: no perturbations, look for a clean one
                confirmed.append((0, 0, moved, i))
                continue
            for sgn, sc in zip(signs, scale):
                if tried >= self.max_rehearsals:
                    break
                robust += inp.probe.try_action(perturbed(row, sgn * sc * self.shift_m, sgn * sc * self.twist_rad)).success
                tried += 1
            confirmed.append((clean, robust, 0.0, i))
            if robust == self.perturbations:
                break
        # clean before disturbing, then more robust, then (disturbing ones) less disturbance, then rank
        ranked = sorted(confirmed, key=lambda c: (-c[0], -c[1], c[2], c[3]))
        order = [i for *_, i in ranked]
        chosen = set(order)
        rest = [i for i in range(len(cands)) if i not in chosen]
        out = cands[order + rest].copy() if len(cands) else cands
        for k, (clean, robust, _, _) in enumerate(ranked):
            out[k, 0] = (1.0 + robust + clean * (1.0 + self.perturbations)) / (2.0 * (1.0 + self.perturbations))
        out[len(order):, 0] = 0.0
        self.last_stats = {"candidates": int(len(cands)), "rehearsals": tried, "confirmed": len(order),
                           "clean": int(sum(c[0] for c in confirmed)),
                           "robust": int(max((c[1] for c in confirmed), default=-1)),
                           "rehearsal_outcomes": outcomes, "wall_s": time.perf_counter() - t0}
        return out


def attribution_oracle() -> PhysicsOracleDetector:
    """The physics oracle as failure attribution uses it: stop at the first grasp that succeeds in
    the mirror (no perturbations), at most 10 rehearsals per failed attempt."""
    return PhysicsOracleDetector(name="physics-oracle (attribution)", perturbations=0, max_rehearsals=10)

"""Detectors that fail or degrade on purpose, for the crash-isolation and regression-check tests (module:callable)."""

import ctypes
import os

import numpy as np

from sbgrasp.detectors.antipodal import AntipodalDetector
from sbgrasp.detectors.oracle import OracleDetector


class SegfaultOnTrialOne(OracleDetector):
    """The oracle, except that trial 1 kills its process with a segmentation fault."""

    name = "segfault_on_trial_one"

    def detect(self, inp):
        if inp.trial == 1:
            ctypes.string_at(0)  # dereference NULL: SIGSEGV
        return super().detect(inp)


class RaiseOnTrialZero(OracleDetector):
    name = "raise_on_trial_zero"

    def detect(self, inp):
        if inp.trial == 0:
            raise RuntimeError("detector exploded on purpose")
        return super().detect(inp)


class SlowOracle(OracleDetector):
    """The oracle, slowed down so that a test can kill a run in the middle."""

    name = "slow_oracle"

    def detect(self, inp):
        import time

        time.sleep(float(os.environ.get("SBGRASP_TEST_DELAY_S", "1.0")))
        return super().detect(inp)


def empty_detector(inp):
    """A plain function detector that never finds a grasp."""
    return np.zeros((0, 17))


def shifted(grasps, axis: int, metres: float):
    """Grasp rows moved ``metres`` along their own rotation column ``axis`` (0 approach, 1 closing)."""
    g = np.array(grasps, dtype=np.float64, copy=True)
    if len(g):
        g[:, 13:16] += metres * g[:, 4:13].reshape(-1, 3, 3)[:, :, axis]
    return g


class ShiftedOracle(OracleDetector):
    """A deliberately degraded detector: the oracle's grasps pulled back 2 cm along the approach, so
    the fingertips stop 2 cm short (above a small part instead of around it)."""

    name = "shifted_oracle"

    def detect(self, inp):
        return shifted(super().detect(inp), axis=0, metres=-0.02)


class ShiftedAntipodal(AntipodalDetector):
    """A degraded cloud detector for the AP check: the antipodal grasps moved 2 cm sideways along
    their closing axis, so one finger sits inside the object. (Pulling back along the approach is
    no degradation for AP: the closing line of a pulled-back grasp still crosses most objects.)"""

    name = "shifted_antipodal"

    def detect(self, inp):
        return shifted(super().detect(inp), axis=1, metres=0.02)

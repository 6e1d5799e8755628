"""Detectors that fail on purpose, for the runner's crash-isolation tests (used as module:callable)."""

import ctypes
import os

import numpy as np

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


class ShiftedOracle(OracleDetector):
    """A deliberately degraded detector: the oracle's grasps pulled back 2 cm along the approach, so
    the fingertips stop 2 cm short (above a small part instead of around it)."""

    name = "shifted_oracle"

    def detect(self, inp):
        g = super().detect(inp).copy()
        if len(g):
            approach = g[:, 4:13].reshape(-1, 3, 3)[:, :, 0]
            g[:, 13:16] -= 0.02 * approach
        return g

"""Grasp detectors: the protocol, the registry and the built-in detectors.

A detector takes a :class:`~sbgrasp.detectors.base.DetectorInput` and returns an
N x 17 GraspNet array in the camera frame, sorted by descending score.
"""

from sbgrasp.detectors.base import Detector, DetectorInput, PrivilegedObject  # noqa: F401
from sbgrasp.detectors.registry import available_detectors, load_detector, register_detector  # noqa: F401

"""The value types every layer shares (numpy only; nothing of sbgrasp below it).

- :class:`CameraIntrinsics` (:mod:`sbgrasp.core.camera`): the pinhole model and its pixel
  convention, with the one depth back-projection (:func:`depth_to_points_cam`,
  ``CameraIntrinsics.deproject``) and the one projection (:func:`project_points`,
  ``CameraIntrinsics.project``);
- :func:`invert_transform` / :func:`transform_points` (:mod:`sbgrasp.core.transform`): 4x4 rigid
  transforms as plain arrays;
- :class:`WorkspaceBox` and :data:`DEFAULT_WORKSPACE` (:mod:`sbgrasp.core.workspace`): the box on
  the table where scene objects can be (the cell's);
- :class:`Outcome` / :data:`OUTCOMES` (:mod:`sbgrasp.core.outcome`): the attempt outcome codes;
- :class:`PrivilegedObject` (:mod:`sbgrasp.core.privileged`): ground truth about one scene object,
  which the cell core hands to privileged detectors;
- :data:`SCALE_CLASSES` (:mod:`sbgrasp.core.scale`): the object scale classes.

Everything here imports only numpy and the standard library, so the simulator, the detectors,
the dataset readers and the results readers can all use it (``tests/test_layering.py``).
"""

from sbgrasp.core.camera import CameraIntrinsics, d435_1280x720, d435_640x360, depth_to_points_cam, project_points
from sbgrasp.core.outcome import OUTCOMES, Outcome
from sbgrasp.core.privileged import PrivilegedObject
from sbgrasp.core.scale import SCALE_CLASSES
from sbgrasp.core.transform import invert_transform, transform_points
from sbgrasp.core.workspace import (DEFAULT_WORKSPACE, WORKSPACE_CENTRE_M, WORKSPACE_HEIGHT_M, WORKSPACE_SIZE_M,
                                    WorkspaceBox)

__all__ = [
    "CameraIntrinsics", "d435_1280x720", "d435_640x360", "depth_to_points_cam", "project_points",
    "OUTCOMES", "Outcome", "PrivilegedObject", "SCALE_CLASSES", "invert_transform", "transform_points",
    "DEFAULT_WORKSPACE", "WORKSPACE_CENTRE_M", "WORKSPACE_HEIGHT_M", "WORKSPACE_SIZE_M", "WorkspaceBox",
]

"""Ground truth about one scene object, as the cell core hands it to privileged detectors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PrivilegedObject:
    """Ground truth about one object, given only to privileged detectors (the oracle).

    name: the catalogue name; body_id: its PyBullet body id in the scene; T_world_obj: 4x4 pose of
    the object frame in the world frame (metres); mesh_path: its visual mesh (object frame,
    metres); scale_class: its scale class (:data:`sbgrasp.core.scale.SCALE_CLASSES`, "" where
    unknown); mass_kg: its mass (kg, 0 where unknown).
    """

    name: str
    body_id: int
    T_world_obj: np.ndarray
    mesh_path: str
    scale_class: str = ""
    mass_kg: float = 0.0

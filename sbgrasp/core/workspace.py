"""The workspace: the world-frame box on the table where scene objects can be.

One definition, the cell's (:class:`sbgrasp.sim.cell.CellConfig`'s defaults: a 0.40 x 0.40 m
region centred 0.5 m in front of the arm base, on the table top z = 0) and 0.35 m high:
x 0.3..0.7, y -0.2..0.2, z 0..0.35 m. Detectors get it in ``DetectorInput.workspace_min_m`` /
``workspace_max_m`` (the trial runner passes the env's ``workspace_box()``).
"""

from __future__ import annotations

from dataclasses import dataclass

#: the table region's centre (world frame, m; z = the table top) and size (x, y)
WORKSPACE_CENTRE_M: tuple[float, float, float] = (0.5, 0.0, 0.0)
WORKSPACE_SIZE_M: tuple[float, float] = (0.40, 0.40)
#: how far above the table top the box reaches
WORKSPACE_HEIGHT_M: float = 0.35


@dataclass(frozen=True)
class WorkspaceBox:
    """An axis-aligned world-frame box: ``min_m`` / ``max_m`` corners (m); the table top is ``min_m[2]``."""

    min_m: tuple[float, float, float]
    max_m: tuple[float, float, float]

    def __post_init__(self):
        lo = tuple(float(x) for x in self.min_m)
        hi = tuple(float(x) for x in self.max_m)
        if len(lo) != 3 or len(hi) != 3 or any(a > b for a, b in zip(lo, hi)):
            raise ValueError(f"a workspace box needs 3-vectors min <= max, got {self.min_m}, {self.max_m}")
        object.__setattr__(self, "min_m", lo)
        object.__setattr__(self, "max_m", hi)

    @classmethod
    def around(cls, centre_m=WORKSPACE_CENTRE_M, size_m=WORKSPACE_SIZE_M,
               height_m: float = WORKSPACE_HEIGHT_M) -> "WorkspaceBox":
        """The box over a ``size_m`` (x, y) table region centred at ``centre_m`` (z: the table top),
        ``height_m`` high (the arithmetic of ``Cell.workspace_bounds``, so the corners are the same floats)."""
        cx, cy, cz = (float(v) for v in centre_m)
        hx, hy = float(size_m[0]) / 2, float(size_m[1]) / 2
        return cls((cx - hx, cy - hy, cz), (cx + hx, cy + hy, cz + float(height_m)))


#: the cell's default workspace: x 0.3..0.7, y -0.2..0.2, z 0..0.35 m
DEFAULT_WORKSPACE = WorkspaceBox.around()

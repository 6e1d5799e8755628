"""The cell core's old home: :mod:`sbgrasp.sim.grasp_cell` holds it now (it needs nothing of
gymnasium or of the envs). Re-exported here so that ``from sbgrasp.envs.grasp_cell import
GraspCell`` keeps working; new code imports from :mod:`sbgrasp.sim.grasp_cell`."""

from sbgrasp.sim.grasp_cell import (REACHABILITY_IK_SEED, AttemptReport, GraspCell, GraspPlan,  # noqa: F401
                                    attempt_ik_seed)

__all__ = ["REACHABILITY_IK_SEED", "AttemptReport", "GraspCell", "GraspPlan", "attempt_ik_seed"]

"""The one physics step of the asset build: does each resting pose hold in PyBullet?

Each pose class is placed 0.5 mm above a plane in a :class:`~sbgrasp.sim.world.World` with
the default physics and held for ``POSE_CHECK_S``; it is kept if the body tilts less than
``POSE_CHECK_TILT_DEG``. This is why the asset tools sit above :mod:`sbgrasp.sim`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sbgrasp.assets.stable_poses import quat_xyzw

POSE_CHECK_S = 0.5
POSE_CHECK_TILT_DEG = 5.0


def _link_pose(pb, body):
    """URDF link-frame pose (PyBullet's base pose is the inertial frame)."""
    pos, orn = pb.getBasePositionAndOrientation(body)
    dyn = pb.getDynamicsInfo(body, -1)
    ip, io = pb.invertTransform(dyn[3], dyn[4])
    return pb.multiplyTransforms(pos, orn, ip, io)


def check_poses_in_sim(urdf_path: Path, classes: list[dict], hold_s: float = POSE_CHECK_S,
                       max_tilt_deg: float = POSE_CHECK_TILT_DEG) -> list[bool]:
    """For each pose class: placed 0.5 mm above a plane, does the body stay (tilt < ``max_tilt_deg``)?"""
    from sbgrasp.sim.world import World, quiet_native_output  # pybullet: only when checking

    ok = []
    with quiet_native_output(fds=(1,)):  # PyBullet prints its build banner on connect
        world = World()
    with world:
        pb = world.pb
        for k in classes:
            world.reset()
            plane = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_PLANE), -1, [0, 0, 0])
            pb.changeDynamics(plane, -1, lateralFriction=world.physics.default_lateral_friction)
            q = quat_xyzw(k["R"])
            body = world.load_urdf(urdf_path, (0, 0, k["z"] + 5e-4), q, flags=pb.URDF_USE_INERTIA_FROM_FILE)
            world.step(world.steps_for(hold_s))
            _, q1 = _link_pose(pb, body)
            d = abs(float(np.dot(np.asarray(q1), np.asarray(q))))
            ok.append(2.0 * np.degrees(np.arccos(min(1.0, d))) < max_tilt_deg)
    return ok

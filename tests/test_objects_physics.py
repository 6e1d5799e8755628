"""The shipped objects in PyBullet: they load, fall onto a plane, come to rest and stay there.

The quick versions cover a handful of representative objects; the ``slow``
ones go through the whole library.
"""

from __future__ import annotations

import numpy as np
import pytest

QUICK = ("mug", "fork", "key", "baseball", "banana", "bowl")

SETTLE_MAX_S = 3.0
DRIFT_WINDOW_S = 1.0
MAX_DRIFT_M = 1e-3
MAX_LIN_VEL = 5e-3
MAX_ANG_VEL = 5e-2


def _plane(world):
    pb = world.pb
    col = pb.createCollisionShape(pb.GEOM_PLANE)
    plane = pb.createMultiBody(0, col, -1, [0, 0, 0])
    pb.changeDynamics(plane, -1, lateralFriction=world.physics.default_lateral_friction)
    return plane


def link_pose(world, body):
    """Pose of the URDF link (object) frame.

    PyBullet's base pose is the inertial frame (centre of mass, principal
    axes), not the URDF link frame: undo the local inertial transform.
    """
    pb = world.pb
    pos, orn = pb.getBasePositionAndOrientation(body)
    dyn = pb.getDynamicsInfo(body, -1)
    ip, io = pb.invertTransform(dyn[3], dyn[4])
    p, q = pb.multiplyTransforms(pos, orn, ip, io)
    return np.asarray(p), np.asarray(q)


def _angle_between(q1, q2) -> float:
    d = abs(float(np.dot(np.asarray(q1) / np.linalg.norm(q1), np.asarray(q2) / np.linalg.norm(q2))))
    return 2.0 * float(np.arccos(min(1.0, d)))


def _settle(world, body, still_for_s: float = 0.2, chunk_s: float = 0.05) -> float:
    """Simulated time until the body has been still (speeds under the tolerances) for ``still_for_s``.

    Unlike a single check, a sustained window does not mistake the turning
    point of a rocking motion for rest. Returns at most ``SETTLE_MAX_S`` (+ a chunk).
    """
    n = world.steps_for(chunk_s)
    used, still, need = 0.0, 0, int(round(still_for_s / chunk_s))
    while used < SETTLE_MAX_S:
        world.step(n)
        used += n * world.physics.dt_s
        still = still + 1 if world.is_still(body, MAX_LIN_VEL, MAX_ANG_VEL) else 0
        if still >= need:
            return used - still_for_s  # it was at rest from the start of the still window
    return used


def drop_and_settle(world, info, quat, z0):
    """Drop ``info`` from height ``z0`` in ``quat``; return (settle time, drift over 1 s, |v|, |w|, final pose)."""
    pb = world.pb
    world.reset()
    _plane(world)
    body = world.load_urdf(info.urdf_path, (0, 0, z0), quat, flags=pb.URDF_USE_INERTIA_FROM_FILE)
    used = _settle(world, body)
    p0, q0 = link_pose(world, body)
    world.step(world.steps_for(DRIFT_WINDOW_S))
    p1, q1 = link_pose(world, body)
    lin, ang = pb.getBaseVelocity(body)
    return used, float(np.linalg.norm(p1 - p0)), float(np.linalg.norm(lin)), float(np.linalg.norm(ang)), (p1, q1), body


def check_rests(world, info):
    pose = info.stable_poses[0]
    used, drift, v, w, (p, q), _ = drop_and_settle(world, info, pose.quat_xyzw, pose.z_m + 0.02)
    assert used < SETTLE_MAX_S, f"{info.name} still moving after {SETTLE_MAX_S}s (v={v:.4f}, w={w:.4f})"
    assert drift < MAX_DRIFT_M, f"{info.name} drifted {drift * 1000:.2f} mm in {DRIFT_WINDOW_S}s after settling"
    assert v < MAX_LIN_VEL and w < MAX_ANG_VEL, f"{info.name}: v={v:.4f} m/s, w={w:.4f} rad/s after settling"
    assert p[2] > 0.0, f"{info.name} fell through the plane"
    assert p[2] < max(info.bbox_m) + 0.01


def check_stable_pose(world, info, k):
    """Placed (1 mm above the plane) in stable pose ``k``, the object stays in it."""
    pose = info.stable_poses[k]
    used, drift, v, w, (p, q), _ = drop_and_settle(world, info, pose.quat_xyzw, pose.z_m + 0.001)
    tilt = _angle_between(q, pose.quat_xyzw)
    assert tilt < np.radians(12.0), f"{info.name} pose {k} (p={pose.probability:.2f}) tipped by {np.degrees(tilt):.1f} deg"
    assert abs(p[2] - pose.z_m) < 0.004, f"{info.name} pose {k}: rests at z={p[2]:.4f}, meta says {pose.z_m:.4f}"


# --------------------------------------------------------------------------- quick


@pytest.mark.parametrize("name", QUICK)
def test_quick_objects_fall_and_rest(world, shipped_catalogue, name):
    check_rests(world, shipped_catalogue.get(name))


@pytest.mark.parametrize("name", ("mug", "sugar_box", "scissors"))
def test_quick_stable_poses_really_rest(world, shipped_catalogue, name):
    info = shipped_catalogue.get(name)
    for k in range(min(3, len(info.stable_poses))):
        check_stable_pose(world, info, k)


def test_dynamics_match_urdf(world, shipped_catalogue):
    """PyBullet reads the mass, the centre of mass and (with the flag) the inertia from the URDF."""
    pb = world.pb
    for name in QUICK:
        info = shipped_catalogue.get(name)
        import json

        meta = json.loads((info.folder / "meta.json").read_text())
        body = world.load_urdf(info.urdf_path, (0, 0, 1), flags=pb.URDF_USE_INERTIA_FROM_FILE)
        dyn = pb.getDynamicsInfo(body, -1)
        assert dyn[0] == pytest.approx(info.mass_kg, rel=1e-6)
        assert np.allclose(dyn[3], meta["com_m"], atol=1e-6)
        principal = np.sort(np.linalg.eigvalsh(np.asarray(meta["inertia_kg_m2"])))
        assert np.allclose(np.sort(dyn[2]), principal, rtol=1e-3, atol=1e-12)
        assert dyn[1] == pytest.approx(info.friction)
        world.remove_body(body)


def test_collision_compound_keeps_cavities(world, shipped_catalogue):
    """PyBullet turns each OBJ group into its own hull: a ray down into the mug / bowl hits the inside floor."""
    pb = world.pb
    for name in ("mug", "bowl", "cup"):
        info = shipped_catalogue.get(name)
        world.reset()
        # upright, bottom on z=0
        body = world.load_urdf(info.urdf_path, (0, 0, info.bbox_m[2] / 2), flags=pb.URDF_USE_INERTIA_FROM_FILE)
        lo, hi = pb.getAABB(body)
        # the vessel's axis: the middle of the AABB in y, and in x the centre of the body (ignore the handle side)
        import json

        meta = json.loads((info.folder / "meta.json").read_text())
        x_axis = 0.0 if name != "mug" else -info.bbox_m[0] / 2 + (info.bbox_m[1] / 2)
        hit = pb.rayTest([x_axis, 0, 1.0], [x_axis, 0, -1.0])[0]
        assert hit[0] == body
        assert hit[3][2] < 0.25 * info.bbox_m[2], f"{name}: ray stopped at z={hit[3][2]:.3f}, the cavity is filled"
        assert meta["collision"]["n_hulls"] > 1


# --------------------------------------------------------------------------- whole library


@pytest.mark.slow
def test_every_object_falls_and_rests(world, shipped_catalogue):
    failures = []
    for info in shipped_catalogue:
        try:
            check_rests(world, info)
        except AssertionError as exc:
            failures.append(str(exc).splitlines()[0])
    assert not failures, "\n".join(failures)


@pytest.mark.slow
def test_every_object_rests_from_upright_drop(world, shipped_catalogue):
    """Dropped from 3 cm in its modelling orientation (not a stable pose), each object settles."""
    failures = []
    for info in shipped_catalogue:
        used, drift, v, w, _, _ = drop_and_settle(world, info, (0, 0, 0, 1), max(info.bbox_m) / 2 + 0.03)
        if used >= SETTLE_MAX_S + 1.0 or drift > 2 * MAX_DRIFT_M:
            failures.append(f"{info.name}: settle {used:.2f}s drift {drift * 1000:.2f} mm v={v:.4f} w={w:.4f}")
    assert not failures, "\n".join(failures)


@pytest.mark.slow
def test_every_stable_pose_rests(world, shipped_catalogue):
    failures = []
    for info in shipped_catalogue:
        for k in range(len(info.stable_poses)):
            try:
                check_stable_pose(world, info, k)
            except AssertionError as exc:
                failures.append(str(exc).splitlines()[0])
    assert not failures, "\n".join(failures)


def test_mass_floor_raises_only_lighter_objects_and_scales_their_inertia(shipped_catalogue):
    from sbgrasp.sim.world import PhysicsConfig, World

    def dynamics(floor, name):
        with World(PhysicsConfig(min_object_mass_kg=floor)) as w:
            body = w.load_object(shipped_catalogue.get(name).urdf_path, (0, 0, 1))
            mass, _, inertia = w.pb.getDynamicsInfo(body, -1)[:3]
            return mass, np.asarray(inertia), np.asarray(w.pb.getDynamicsInfo(body, -1)[3])

    m0, i0, c0 = dynamics(0.0, "plastic_nut")       # 1 g as built
    m1, i1, c1 = dynamics(0.005, "plastic_nut")
    assert m0 == pytest.approx(0.001) and m1 == pytest.approx(0.005)
    np.testing.assert_allclose(i1, 5 * i0, rtol=1e-6)
    np.testing.assert_allclose(c1, c0)               # centre of mass kept
    heavy0, hi0, _ = dynamics(0.0, "mug")
    heavy1, hi1, _ = dynamics(0.005, "mug")
    assert heavy1 == heavy0 and np.array_equal(hi1, hi0)


def test_the_shipped_cell_simulates_parts_under_5_g_at_5_g(shipped_catalogue):
    """The cell's default physics lifts the nut (1 g) and the bolt (3.6 g) to 5 g, nothing else."""
    from sbgrasp.sim.cell import CellConfig
    from sbgrasp.sim.world import World

    with World(CellConfig().physics) as w:
        masses = {name: w.pb.getDynamicsInfo(w.load_object(shipped_catalogue.get(name).urdf_path, (0, i, 1)), -1)[0]
                  for i, name in enumerate(("plastic_nut", "plastic_bolt", "mug"))}
    assert masses["plastic_nut"] == pytest.approx(0.005) and masses["plastic_bolt"] == pytest.approx(0.005)
    assert masses["mug"] == pytest.approx(shipped_catalogue.get("mug").mass_kg)

"""sbgrasp.core: the shared value types, and the one projection / back-projection against the
implementations it replaced (their code is kept here, verbatim, as the reference; the old
DetectorInput.point_cloud lives on in the standalone remote_server.py): the results must be
bit-identical."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sbgrasp.core import (DEFAULT_WORKSPACE, OUTCOMES, SCALE_CLASSES, WORKSPACE_CENTRE_M, WORKSPACE_HEIGHT_M,
                          WORKSPACE_SIZE_M, CameraIntrinsics, Outcome, WorkspaceBox, d435_640x360,
                          depth_to_points_cam, invert_transform, project_points, transform_points)

# ----------------------------------------------------------------------------- the replaced code


def _old_sim_depth_to_points_cam(depth_m, intrinsics):  # sbgrasp/sim/camera.py
    d = np.asarray(depth_m, dtype=np.float64)
    v, u = np.nonzero(np.isfinite(d) & (d > 0.0))
    z = d[v, u]
    pts = np.stack(((u - intrinsics.cx) * z / intrinsics.fx, (v - intrinsics.cy) * z / intrinsics.fy, z), axis=1)
    return pts, np.stack((u, v), axis=1)


def _old_detector_input_point_cloud(depth_m, K, T_world_cam, frame="camera", stride=1):  # detectors/base.py
    # the served detectors' Observation.point_cloud is that code, verbatim (remote_server.py stands
    # alone: numpy and the standard library only), so it is the reference and stays in step
    from sbgrasp.detectors.remote_server import Observation

    return Observation(depth_m, K, T_world_cam).point_cloud(frame, stride=stride)


def _old_frame_cloud(depth, intrinsics_vec, segmentation):  # data/layout.py Frame.cloud
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    fx, fy, cx, cy = intrinsics_vec[:4]
    pts = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1)
    return pts, segmentation[v, u].astype(np.int64)


def _old_sim_project_points(points_cam, intrinsics):  # sbgrasp/sim/camera.py
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    return np.stack(
        (intrinsics.fx * p[:, 0] / p[:, 2] + intrinsics.cx, intrinsics.fy * p[:, 1] / p[:, 2] + intrinsics.cy),
        axis=1,
    )


def _old_training_project(points, K):  # sbgrasp/training/detect.py
    z = np.maximum(points[..., 2], 1e-6)
    u = K[0, 0] * points[..., 0] / z + K[0, 2]
    v = K[1, 1] * points[..., 1] / z + K[1, 2]
    return np.stack([u, v], axis=-1)


def _old_view_inverse(T):  # sbgrasp/sim/camera.py view_matrix
    R, t = T[:3, :3], T[:3, 3]
    T_cam_world = np.eye(4)
    T_cam_world[:3, :3] = R.T
    T_cam_world[:3, 3] = -R.T @ t
    return T_cam_world


def _random_pose(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, rng.uniform(-1, 1, 3)
    return T


def _random_case(rng, dtype):
    h, w = int(rng.integers(5, 60)), int(rng.integers(5, 80))
    intr = CameraIntrinsics(width=w, height=h, fx=rng.uniform(20, 900), fy=rng.uniform(20, 900),
                            cx=rng.uniform(0, w), cy=rng.uniform(0, h))
    depth = rng.uniform(0.05, 2.0, (h, w)).astype(dtype)
    mask = rng.random((h, w))
    depth[mask < 0.15] = 0.0
    depth[(mask >= 0.15) & (mask < 0.2)] = -0.3
    depth[(mask >= 0.2) & (mask < 0.22)] = np.nan  # never a point (NaN > 0 is False for all three)
    return intr, depth


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    assert np.array_equal(a, b, equal_nan=True)


# ----------------------------------------------------------------------------- bit-identical


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_back_projection_is_bit_identical_to_the_three_it_replaced(dtype):
    from sbgrasp.data.layout import Frame
    from sbgrasp.detectors.base import DetectorInput
    from sbgrasp.sim.camera import CameraFrame

    rng = np.random.default_rng(1234)
    for _ in range(40):
        intr, depth = _random_case(rng, dtype)
        T = _random_pose(rng)
        pts, pix = depth_to_points_cam(depth, intr)
        old_pts, old_pix = _old_sim_depth_to_points_cam(depth, intr)
        _same(pts, old_pts)
        _same(pix, old_pix)
        _same(intr.deproject(depth)[0], old_pts)
        # the simulator's frames
        seg = rng.integers(-1, 5, depth.shape).astype(np.int32)
        cf = CameraFrame(depth_m=depth, depth_clean_m=depth, rgb=None, segmentation=seg, intrinsics=intr,
                         T_world_cam=T, noise="none", render_time_s=0.0, renderer="tiny")
        cam_pts, labels = cf.point_cloud("camera")
        _same(cam_pts, old_pts)
        _same(labels, seg[old_pix[:, 1], old_pix[:, 0]].astype(np.int32))
        _same(cf.point_cloud("world")[0], old_pts @ T[:3, :3].T + T[:3, 3])
        # DetectorInput.point_cloud, every stride and both frames
        for K, T_in in ((intr.K, T), (intr.K.astype(np.float32), T.astype(np.float32))):
            inp = DetectorInput(depth_m=depth, intrinsics=K, T_world_cam=T_in)
            for stride in (1, 2, 3):
                for frame in ("camera", "world"):
                    _same(inp.point_cloud(frame, stride=stride),
                          _old_detector_input_point_cloud(depth, K, T_in, frame, stride))
        # the dataset frames
        vec = np.array([intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height], dtype=np.float64)
        fr = Frame(scene_id="s", frame=0, depth_m=depth, depth_clean_m=depth, segmentation=seg.astype(np.uint8),
                   intrinsics=vec, T_world_cam=T, T_cam_obj=np.zeros((0, 4, 4)), object_names=[],
                   clean_points=np.zeros((0, 3)), clean_labels=np.zeros(0))
        new_pts, new_lab = fr.cloud()
        ref_pts, ref_lab = _old_frame_cloud(depth, vec, seg.astype(np.uint8))
        _same(new_pts, ref_pts)
        _same(new_lab, ref_lab)
        _same(fr.K, np.array([[vec[0], 0, vec[2]], [0, vec[1], vec[3]], [0, 0, 1.0]]))


def test_projection_is_bit_identical_to_the_two_it_replaced():
    from sbgrasp.sim.camera import project_points as sim_project_points
    from sbgrasp.training.detect import MIN_DRAW_Z_M, gripper_segments

    rng = np.random.default_rng(99)
    for _ in range(40):
        intr, _ = _random_case(rng, np.float64)
        p = rng.normal(size=(int(rng.integers(1, 50)), 3))
        p[:, 2] = rng.uniform(-0.5, 3.0, len(p))
        p[0, 2] = 0.0
        with np.errstate(divide="ignore", invalid="ignore"):  # z = 0 included
            _same(project_points(p, intr), _old_sim_project_points(p, intr))
            _same(sim_project_points(p, intr), _old_sim_project_points(p, intr))
            _same(intr.project(p[0]), _old_sim_project_points(p[0], intr))  # one point: (1, 2)
        segs = p[: (len(p) // 2) * 2].reshape(-1, 2, 3)  # the shape draw_grasps projects
        _same(intr.project(segs, min_z_m=MIN_DRAW_Z_M), _old_training_project(segs, intr.K))
        for dtype in (np.float32, np.float64):  # what draw_grasps projects: gripper outlines
            g = np.zeros(17, dtype)
            g[1], g[2], g[3] = rng.uniform(0.01, 0.1), 0.02, rng.uniform(0.0, 0.04)
            g[4:13] = _random_pose(rng)[:3, :3].reshape(9)
            g[13:16] = rng.uniform(-0.2, 0.2, 3) + (0.0, 0.0, rng.uniform(-0.05, 0.8))
            outline = gripper_segments(g)
            _same(intr.project(outline, min_z_m=MIN_DRAW_Z_M), _old_training_project(outline, intr.K))


def test_transforms_are_bit_identical_to_the_inline_ones():
    from sbgrasp.sim.camera import points_cam_to_world, view_matrix

    rng = np.random.default_rng(5)
    for _ in range(20):
        T = _random_pose(rng)
        p = rng.normal(size=(17, 3))
        _same(transform_points(T, p), p @ T[:3, :3].T + T[:3, 3])
        _same(points_cam_to_world(p, T), p @ T[:3, :3].T + T[:3, 3])
        _same(invert_transform(T), _old_view_inverse(T))
        _same(view_matrix(T), np.diag([1.0, -1.0, -1.0, 1.0]) @ _old_view_inverse(T))
        np.testing.assert_allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)


# ----------------------------------------------------------------------------- the types


def test_intrinsics_constructors_agree():
    intr = d435_640x360()
    assert CameraIntrinsics.from_K(intr.K, intr.width, intr.height) == intr
    vec = np.array([intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height], dtype=np.float64)
    assert CameraIntrinsics.from_vector(vec) == intr
    with pytest.raises(ValueError, match="depth shape"):
        depth_to_points_cam(np.ones((3, 3)), intr)
    with pytest.raises(ValueError, match="stride"):
        intr.deproject(np.ones(intr.shape), stride=0)


def test_the_simulator_re_exports_the_core_intrinsics():
    from sbgrasp.sim import camera

    assert camera.CameraIntrinsics is CameraIntrinsics
    assert camera.depth_to_points_cam is depth_to_points_cam and camera.project_points is project_points
    assert camera.DEFAULT_WORKSPACE_CENTRE_M == WORKSPACE_CENTRE_M


def test_outcomes_are_plain_strings_in_the_old_order():
    assert OUTCOMES == ("success", "no_grasp", "unreachable", "collision", "empty", "slipped", "wrong_object",
                        "physics_error")
    assert all(type(o) is str for o in OUTCOMES)
    assert Outcome.SUCCESS == "success" and Outcome("slipped") is Outcome.SLIPPED
    assert str(Outcome.NO_GRASP) == f"{Outcome.NO_GRASP}" == "no_grasp"
    assert json.dumps({"outcome": Outcome.EMPTY}) == '{"outcome": "empty"}'
    assert {Outcome.COLLISION: 1}["collision"] == 1


def test_every_layer_uses_the_one_definition():
    import sbgrasp.catalogue
    import sbgrasp.sim.attempt
    import sbgrasp.trials.results

    assert sbgrasp.sim.attempt.OUTCOMES is OUTCOMES
    assert sbgrasp.trials.results.OUTCOMES is OUTCOMES
    assert sbgrasp.catalogue.SCALE_CLASSES is SCALE_CLASSES
    assert sbgrasp.trials.results.SCALE_CLASSES is SCALE_CLASSES


def test_the_workspace_is_the_cells():
    from sbgrasp.detectors.base import DetectorInput
    from sbgrasp.sim.cell import Cell, CellConfig

    assert DEFAULT_WORKSPACE.min_m == (0.3, -0.2, 0.0) and DEFAULT_WORKSPACE.max_m == (0.7, 0.2, 0.35)
    cfg = CellConfig()
    assert tuple(cfg.workspace_centre_m) == WORKSPACE_CENTRE_M
    assert tuple(cfg.workspace_size_m) == WORKSPACE_SIZE_M
    assert getattr(cfg, "workspace_height_m", WORKSPACE_HEIGHT_M) == WORKSPACE_HEIGHT_M

    class _Cell:  # Cell.workspace_bounds reads only the config
        config = cfg

    lo, hi = Cell.workspace_bounds(_Cell())
    assert (float(lo[0]), float(lo[1])) == DEFAULT_WORKSPACE.min_m[:2]
    assert (float(hi[0]), float(hi[1])) == DEFAULT_WORKSPACE.max_m[:2]
    inp = DetectorInput(depth_m=np.zeros((4, 4), np.float32), intrinsics=np.eye(3), T_world_cam=np.eye(4))
    assert (inp.workspace_min_m, inp.workspace_max_m) == (DEFAULT_WORKSPACE.min_m, DEFAULT_WORKSPACE.max_m)
    from sbgrasp.evaluation.predict import WORKSPACE_HEIGHT_M as predict_height

    assert WORKSPACE_HEIGHT_M == predict_height == 0.35
    with pytest.raises(ValueError):
        WorkspaceBox((1, 0, 0), (0, 1, 1))

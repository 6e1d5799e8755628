"""sbgrasp.core: the shared value types, and the one projection / back-projection.

The back-projection and projection are checked against values worked out by hand (a small
camera whose arithmetic is exact in binary), against the properties that define them (pixel
order, which pixels count, round trips, the depth clamp) and against golden digests of their
float64 output on the D435 camera, recorded once: trial results depend on the last bit of these
numbers, so a reordered formula must fail here. Every consumer (the simulator's frames,
``DetectorInput.point_cloud``, the dataset frames, the standalone server's ``Observation``) must
give bit for bit what ``depth_to_points_cam`` gives."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from sbgrasp.core import (DEFAULT_WORKSPACE, OUTCOMES, SCALE_CLASSES, WORKSPACE_CENTRE_M, WORKSPACE_HEIGHT_M,
                          WORKSPACE_SIZE_M, CameraIntrinsics, Outcome, WorkspaceBox, d435_640x360,
                          depth_to_points_cam, invert_transform, project_points, transform_points)

# ----------------------------------------------------------------------------- a camera worked by hand

# 4 x 3 pixels; every product and quotient below is exact in binary, so the expected values are
# exact too (worked out by hand from x = (u - cx) z / fx, y = (v - cy) z / fy)
HAND = CameraIntrinsics(width=4, height=3, fx=2.0, fy=4.0, cx=1.0, cy=0.5)
HAND_DEPTH = np.array([[0.5, 0.0, -1.0, 1.0],
                       [np.nan, 2.0, np.inf, 0.25],
                       [1.0, 0.5, 0.0, 4.0]])
# the valid pixels (finite and > 0), row-major, as (u, v), and their camera-frame points
HAND_PIXELS = np.array([[0, 0], [3, 0], [1, 1], [3, 1], [0, 2], [1, 2], [3, 2]])
HAND_POINTS = np.array([[-0.25, -0.0625, 0.5],
                        [1.0, -0.125, 1.0],
                        [0.0, 0.25, 2.0],
                        [0.25, 0.03125, 0.25],
                        [-0.5, 0.375, 1.0],
                        [0.0, 0.1875, 0.5],
                        [4.0, 1.5, 4.0]])
# stride 2 keeps rows 0, 2 and columns 0, 2; stride 3 row 0 and columns 0, 3
HAND_STRIDE = {2: ([0, 4], [[0, 0], [0, 2]]), 3: ([0, 1], [[0, 0], [3, 0]])}
# a pose: 90 degrees about z, then (0.5, -0.25, 1.0): (x, y, z) -> (0.5 - y, x - 0.25, z + 1)
HAND_T = np.array([[0.0, -1.0, 0.0, 0.5],
                   [1.0, 0.0, 0.0, -0.25],
                   [0.0, 0.0, 1.0, 1.0],
                   [0.0, 0.0, 0.0, 1.0]])
HAND_T_INV = np.array([[0.0, 1.0, 0.0, 0.25],
                       [-1.0, 0.0, 0.0, 0.5],
                       [0.0, 0.0, 1.0, -1.0],
                       [0.0, 0.0, 0.0, 1.0]])


def _hand_world(points):
    return np.stack((0.5 - points[:, 1], points[:, 0] - 0.25, points[:, 2] + 1.0), axis=1)


def _d435_case(dtype):
    """The D435 640x360 camera and a deterministic depth image (no random generator: the golden
    digests below depend on IEEE arithmetic only) with zero, negative and NaN pixels."""
    intr = d435_640x360()
    i = np.arange(intr.height * intr.width, dtype=np.int64)
    h = (i * 2654435761) % 1000003
    depth = 0.2 + 1.3 * (h / 1000003.0)
    depth[h % 7 == 0] = 0.0
    depth[h % 13 == 1] = -0.5
    depth[h % 17 == 2] = np.nan
    return intr, depth.reshape(intr.shape).astype(dtype)


def _digest(a) -> str:
    a = np.ascontiguousarray(a)
    assert a.dtype == np.float64
    return hashlib.sha256(a.tobytes()).hexdigest()[:16]


# sha256 (first 16 hex digits) of the float64 bytes of depth_to_points_cam(*_d435_case(dtype))
# and of project_points of those points shifted by (0.01, -0.02, 0.03), recorded once from the
# code of commit 59834fd. A change means the last bits moved, and trial results with them:
# re-record only for an intended change, after `scripts/same_outcomes.py` on the shipped protocols.
GOLDEN_POINTS = {"float32": "fbf1d8b8a23160d8", "float64": "a1354df9cdc58ff6"}
GOLDEN_PROJECTED = {"float32": "a2f6226177f5c923", "float64": "9759fe12e1f85eaa"}
GOLDEN_COUNT = 171547  # valid pixels of the case (both dtypes)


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
    assert a.shape == b.shape and a.dtype == b.dtype, (a.shape, a.dtype, b.shape, b.dtype)
    assert np.array_equal(a, b, equal_nan=True)


# ----------------------------------------------------------------------------- back-projection


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_back_projection_by_hand(dtype):
    depth = HAND_DEPTH.astype(dtype)
    pts, pix = depth_to_points_cam(depth, HAND)
    _same(pts, HAND_POINTS)  # float64 points from a float32 image too
    assert np.array_equal(pix, HAND_PIXELS) and pix.dtype.kind == "i"
    _same(HAND.deproject(depth)[0], HAND_POINTS)
    for stride, (rows, pixels) in HAND_STRIDE.items():  # full-image pixel coordinates
        s_pts, s_pix = depth_to_points_cam(depth, HAND, stride=stride)
        _same(s_pts, HAND_POINTS[rows])
        assert np.array_equal(s_pix, pixels)
    empty_pts, empty_pix = depth_to_points_cam(np.zeros(HAND.shape, dtype), HAND)
    assert empty_pts.shape == (0, 3) and empty_pix.shape == (0, 2)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_every_consumer_back_projects_the_hand_case(dtype):
    from sbgrasp.data.layout import Frame
    from sbgrasp.detectors.base import DetectorInput
    from sbgrasp.sim.camera import CameraFrame

    depth = HAND_DEPTH.astype(dtype)
    seg = np.arange(12, dtype=np.int32).reshape(3, 4) - 1  # label = 4 v + u - 1
    labels = 4 * HAND_PIXELS[:, 1] + HAND_PIXELS[:, 0] - 1
    cf = CameraFrame(depth_m=depth, depth_clean_m=np.zeros_like(depth), rgb=None, segmentation=seg,
                     intrinsics=HAND, T_world_cam=HAND_T, noise="none", render_time_s=0.0, renderer="tiny")
    cam_pts, cam_labels = cf.point_cloud("camera")
    _same(cam_pts, HAND_POINTS)
    _same(cam_labels, labels.astype(np.int32))
    _same(cf.point_cloud("world")[0], _hand_world(HAND_POINTS))
    assert cf.point_cloud("camera", clean=True)[0].shape == (0, 3)  # the clean image is all zeros
    with pytest.raises(ValueError, match="frame"):
        cf.point_cloud("robot")
    inp = DetectorInput(depth_m=depth, intrinsics=HAND.K, T_world_cam=HAND_T)
    _same(inp.point_cloud("camera"), HAND_POINTS)
    _same(inp.point_cloud("world"), _hand_world(HAND_POINTS))
    _same(inp.point_cloud("camera", stride=2), HAND_POINTS[HAND_STRIDE[2][0]])
    _same(inp.point_cloud("world", stride=3), _hand_world(HAND_POINTS[HAND_STRIDE[3][0]]))
    vec = np.array([2.0, 4.0, 1.0, 0.5, 4, 3], dtype=np.float64)
    fr = Frame(scene_id="s", frame=0, depth_m=depth, depth_clean_m=depth, segmentation=(seg + 1).astype(np.uint8),
               intrinsics=vec, T_world_cam=HAND_T, T_cam_obj=np.zeros((0, 4, 4)), object_names=[],
               clean_points=np.zeros((0, 3)), clean_labels=np.zeros(0))
    fr_pts, fr_labels = fr.cloud()
    _same(fr_pts, HAND_POINTS)
    _same(fr_labels, (labels + 1).astype(np.int64))
    _same(fr.K, np.array([[2.0, 0.0, 1.0], [0.0, 4.0, 0.5], [0.0, 0.0, 1.0]]))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_back_projection_properties(dtype):
    """Which pixels count and in what order, z exact, and the round trip through the projection
    (to 1e-9 px: a float32 computation would be off by about 1e-4 px)."""
    rng = np.random.default_rng(1234)
    for _ in range(40):
        intr, depth = _random_case(rng, dtype)
        pts, pix = depth_to_points_cam(depth, intr)
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(depth) & (depth > 0)
        assert np.array_equal(pix[:, ::-1], np.argwhere(valid))  # (u, v) of every valid pixel, row-major
        assert pts.dtype == np.float64
        _same(pts[:, 2], depth[pix[:, 1], pix[:, 0]].astype(np.float64))
        np.testing.assert_allclose(project_points(pts, intr), pix, rtol=0, atol=1e-9)
        for stride in (2, 3):
            s_pts, s_pix = depth_to_points_cam(depth, intr, stride=stride)
            keep = (pix[:, 0] % stride == 0) & (pix[:, 1] % stride == 0)
            _same(s_pts, pts[keep])
            _same(s_pix, pix[keep])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_back_projection_golden_digest(dtype):
    intr, depth = _d435_case(dtype)
    pts, pix = depth_to_points_cam(depth, intr)
    assert len(pts) == GOLDEN_COUNT
    assert _digest(pts) == GOLDEN_POINTS[np.dtype(dtype).name]
    shifted = pts + np.array([0.01, -0.02, 0.03])
    assert _digest(project_points(shifted, intr)) == GOLDEN_PROJECTED[np.dtype(dtype).name]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_every_consumer_is_bit_identical_to_the_one_back_projection(dtype):
    from sbgrasp.data.layout import Frame
    from sbgrasp.detectors.base import DetectorInput
    from sbgrasp.detectors.remote_server import Observation
    from sbgrasp.sim.camera import CameraFrame

    rng = np.random.default_rng(4321)
    for _ in range(40):
        intr, depth = _random_case(rng, dtype)
        T = _random_pose(rng)
        pts, pix = depth_to_points_cam(depth, intr)
        world = transform_points(T, pts)
        seg = rng.integers(-1, 5, depth.shape).astype(np.int32)
        cf = CameraFrame(depth_m=depth, depth_clean_m=depth, rgb=None, segmentation=seg, intrinsics=intr,
                         T_world_cam=T, noise="none", render_time_s=0.0, renderer="tiny")
        cam_pts, labels = cf.point_cloud("camera")
        _same(cam_pts, pts)
        _same(labels, seg[pix[:, 1], pix[:, 0]])
        _same(cf.point_cloud("world")[0], world)
        for K, T_in in ((intr.K, T), (intr.K.astype(np.float32), T.astype(np.float32))):
            inp = DetectorInput(depth_m=depth, intrinsics=K, T_world_cam=T_in)
            # the standalone server (numpy and the standard library only) has its own copy of the
            # computation: it must stay in step with the package's
            obs = Observation(depth, K, T_in)
            for stride in (1, 2, 3):
                cam = depth_to_points_cam(depth, inp.camera_intrinsics, stride=stride)[0]
                for frame in ("camera", "world"):
                    expected = cam if frame == "camera" else transform_points(T_in, cam)
                    _same(inp.point_cloud(frame, stride=stride), expected)
                    _same(obs.point_cloud(frame, stride=stride), expected)
        vec = np.array([intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height], dtype=np.float64)
        fr = Frame(scene_id="s", frame=0, depth_m=depth, depth_clean_m=depth, segmentation=seg.astype(np.uint8),
                   intrinsics=vec, T_world_cam=T, T_cam_obj=np.zeros((0, 4, 4)), object_names=[],
                   clean_points=np.zeros((0, 3)), clean_labels=np.zeros(0))
        fr_pts, fr_labels = fr.cloud()
        _same(fr_pts, pts)
        _same(fr_labels, seg.astype(np.uint8)[pix[:, 1], pix[:, 0]].astype(np.int64))
        _same(fr.K, intr.K)


# ----------------------------------------------------------------------------- projection


def test_projection_by_hand():
    from sbgrasp.sim.camera import project_points as sim_project_points
    from sbgrasp.training.detect import MIN_DRAW_Z_M

    p = np.array([[1.0, -0.5, 2.0],   # u = 2 * 1 / 2 + 1, v = 4 * -0.5 / 2 + 0.5
                  [-3.0, 1.5, 0.5],
                  [0.0, 0.0, 1.0]])   # the principal point
    uv = np.array([[2.0, -0.5], [-11.0, 12.5], [1.0, 0.5]])
    assert sim_project_points is project_points
    _same(project_points(p, HAND), uv)
    _same(HAND.project(p), uv)
    _same(HAND.project(p.astype(np.float32)), uv)  # float64 pixels from float32 points
    _same(HAND.project(p[0]), uv[:1])  # one point: (1, 2)
    _same(HAND.project(p.reshape(-1)), uv)  # a flat input is read as rows
    _same(HAND.project(np.stack([p, p[::-1]])), np.stack([uv, uv[::-1]]))  # (..., 3) -> (..., 2)
    with np.errstate(divide="ignore", invalid="ignore"):  # on the image plane: inf, or nan for 0 / 0
        _same(HAND.project([[1.0, 0.0, 0.0], [-1.0, 1.0, 0.0]]), [[np.inf, np.nan], [-np.inf, np.inf]])
    with pytest.raises(ValueError, match="3 coordinates"):
        HAND.project(np.zeros((2, 2)))
    # the depth clamp: z below min_z_m is read as min_z_m, z above it is left alone
    behind = np.array([[1.0, 2.0, -1.0], [1.0, 2.0, 0.25], [1.0, 2.0, 0.5], [1.0, 2.0, 2.0]])
    _same(HAND.project(behind, min_z_m=0.5), [[5.0, 16.5], [5.0, 16.5], [5.0, 16.5], [2.0, 4.5]])
    assert MIN_DRAW_Z_M == 1e-6


def test_projection_of_gripper_outlines_clamps_only_what_is_behind():
    """What draw_grasps projects: gripper outlines (k, 2, 3), some reaching behind the camera."""
    from sbgrasp.training.detect import MIN_DRAW_Z_M, gripper_segments

    rng = np.random.default_rng(99)
    behind_seen = 0
    for _ in range(40):
        intr, _ = _random_case(rng, np.float64)
        for dtype in (np.float32, np.float64):
            g = np.zeros(17, dtype)
            g[1], g[2], g[3] = rng.uniform(0.01, 0.1), 0.02, rng.uniform(0.0, 0.04)
            g[4:13] = _random_pose(rng)[:3, :3].reshape(9)
            g[13:16] = rng.uniform(-0.2, 0.2, 3) + (0.0, 0.0, rng.uniform(-0.05, 0.8))
            outline = gripper_segments(g)
            uv = intr.project(outline, min_z_m=MIN_DRAW_Z_M)
            assert uv.shape == outline.shape[:-1] + (2,) and uv.dtype == np.float64
            front = outline[..., 2] >= MIN_DRAW_Z_M
            behind_seen += int((~front).sum())
            with np.errstate(divide="ignore", invalid="ignore"):
                _same(uv[front], intr.project(outline[front]))
            clamped = outline[~front].astype(np.float64)
            clamped[:, 2] = MIN_DRAW_Z_M
            _same(uv[~front], intr.project(clamped))
    assert behind_seen > 0  # the cases do reach behind the camera


# ----------------------------------------------------------------------------- transforms


def test_transforms_by_hand():
    from sbgrasp.sim.camera import points_cam_to_world, points_world_to_cam, view_matrix

    _same(invert_transform(HAND_T), HAND_T_INV)
    _same(view_matrix(HAND_T), np.diag([1.0, -1.0, -1.0, 1.0]) @ HAND_T_INV)
    _same(view_matrix(HAND_T)[1], [1.0, 0.0, 0.0, -0.5])  # GL y is up: the camera's -y
    _same(transform_points(HAND_T, HAND_POINTS), _hand_world(HAND_POINTS))
    _same(points_cam_to_world(HAND_POINTS, HAND_T), _hand_world(HAND_POINTS))
    _same(points_world_to_cam(_hand_world(HAND_POINTS), HAND_T), HAND_POINTS)
    _same(transform_points(HAND_T, [1.0, 2.0, 3.0]), [[-1.5, 0.75, 4.0]])  # one point: (1, 3)


def test_transform_properties():
    from sbgrasp.sim.camera import points_cam_to_world, view_matrix

    rng = np.random.default_rng(5)
    for _ in range(20):
        T = _random_pose(rng)
        p = rng.normal(size=(17, 3))
        Ti = invert_transform(T)
        _same(Ti[:3, :3], T[:3, :3].T)  # the rotation transposed, exactly: no general inverse
        _same(Ti[3], [0.0, 0.0, 0.0, 1.0])
        np.testing.assert_allclose(Ti @ T, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(invert_transform(Ti), T, atol=1e-12)
        np.testing.assert_allclose(transform_points(Ti, transform_points(T, p)), p, atol=1e-12)
        np.testing.assert_allclose(transform_points(T, p), (T @ np.c_[p, np.ones(17)].T).T[:, :3], atol=1e-12)
        _same(points_cam_to_world(p, T), transform_points(T, p))
        _same(view_matrix(T), np.diag([1.0, -1.0, -1.0, 1.0]) @ Ti)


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


def test_outcomes_are_plain_strings_in_their_recorded_order():
    assert OUTCOMES == ("success", "no_grasp", "unreachable", "collision", "empty", "slipped", "wrong_object",
                        "physics_error")
    assert all(type(o) is str for o in OUTCOMES)
    assert Outcome.SUCCESS == "success" and Outcome("slipped") is Outcome.SLIPPED
    assert str(Outcome.NO_GRASP) == f"{Outcome.NO_GRASP}" == "no_grasp"
    assert json.dumps({"outcome": Outcome.EMPTY}) == '{"outcome": "empty"}'
    assert {Outcome.COLLISION: 1}["collision"] == 1


def test_an_attempt_row_with_an_outcome_member_is_written_as_with_its_string():
    """The cell reports ``Outcome`` members; ``attempts.jsonl`` lines are what plain strings wrote."""
    import pickle

    from sbgrasp.trials.records import AttemptRecord
    from sbgrasp.trials.results import dumps_record

    for o in Outcome:
        rec = AttemptRecord(trial=0, seed=1, kind="clutter", attempt=2, outcome=o, success=o is Outcome.SUCCESS,
                            detail="", timings_s={"ik": 0.5})
        plain = AttemptRecord(**{**rec.to_dict(), "outcome": o.value})
        assert dumps_record(rec.to_dict()) == dumps_record(plain.to_dict())
        assert f'"outcome":"{o.value}"' in dumps_record(rec.to_dict())
        assert pickle.loads(pickle.dumps(rec)).outcome is o  # the workers' rows cross a pipe pickled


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

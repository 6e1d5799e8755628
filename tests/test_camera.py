"""Camera: intrinsics, poses, projection / depth accuracy of both renderers, point clouds."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sbgrasp.sim.camera import (
    Camera,
    CameraConfig,
    d435_1280x720,
    d435_640x360,
    depth_to_points_cam,
    linearize_depth,
    look_at,
    points_cam_to_world,
    points_world_to_cam,
    project_points,
    workspace_camera_pose,
)
from sbgrasp.sim.noise import d435_axial_sigma_m
from sbgrasp.sim.renderer import prepare_renderer, renderer_state
from sbgrasp.sim.world import World, matrix_to_pos_quat

SMALL = d435_1280x720().scaled(0.25)  # 320x180, fx 231.8


@pytest.fixture(scope="module")
def worlds():
    """One World per renderer (PyBullet cannot mix them in one client); EGL only if it loads."""
    ws = {"tiny": World()}
    prepare_renderer(ws["tiny"], "tiny")
    w = World()
    try:
        prepare_renderer(w, "egl")
        ws["egl"] = w
    except RuntimeError as exc:
        w.close()
        ws["egl_unavailable"] = str(exc)
    yield ws
    for key in ("tiny", "egl"):
        if key in ws:
            ws[key].close()


def fresh_world(worlds, renderer: str) -> World:
    """The (emptied) World for ``renderer``; "any" = EGL if available (faster), else tiny."""
    if renderer == "any":
        renderer = "egl" if "egl" in worlds else "tiny"
    if renderer not in worlds:
        pytest.skip(f"EGL renderer unavailable here: {worlds['egl_unavailable']}")
    w = worlds[renderer]
    w.reset()
    return w


def add_box(world, T_world_box: np.ndarray, half_extents, rgba=(0.8, 0.3, 0.2, 1.0)) -> int:
    pos, quat = matrix_to_pos_quat(T_world_box)
    vs = world.pb.createVisualShape(world.pb.GEOM_BOX, halfExtents=list(half_extents), rgbaColor=list(rgba))
    return world.pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vs,
                                    basePosition=pos, baseOrientation=quat)


def add_table(world, top_z=0.0) -> int:
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.0, top_z - 0.01)
    return add_box(world, T, (1.0, 1.0, 0.01), rgba=(0.6, 0.6, 0.6, 1.0))


def add_camera_aligned_plate(world, T_world_cam, intr, z, u_range, v_range, thickness=1e-4) -> int:
    """A thin plate whose front face (at depth z) projects exactly onto [u0,u1] x [v0,v1]."""
    (u0, u1), (v0, v1) = u_range, v_range
    x0, x1 = (u0 - intr.cx) * z / intr.fx, (u1 - intr.cx) * z / intr.fx
    y0, y1 = (v0 - intr.cy) * z / intr.fy, (v1 - intr.cy) * z / intr.fy
    T_cam_plate = np.eye(4)
    T_cam_plate[:3, 3] = ((x0 + x1) / 2, (y0 + y1) / 2, z + thickness / 2)
    return add_box(world, T_world_cam @ T_cam_plate, ((x1 - x0) / 2, (y1 - y0) / 2, thickness / 2))


# ----------------------------------------------------------------------------- pure


def test_intrinsics_halving_is_pixel_centre_consistent():
    full = d435_1280x720()
    assert (full.width, full.height, full.fx, full.fy, full.cx, full.cy) == (1280, 720, 927.17, 927.37, 651.32, 349.62)
    half = d435_640x360()
    assert (half.width, half.height) == (640, 360)
    assert half.fx == pytest.approx(463.585, abs=1e-12) and half.fy == pytest.approx(463.685, abs=1e-12)
    # image edges fixed: c' = (c + 0.5) / 2 - 0.5
    assert half.cx == pytest.approx(325.41, abs=1e-12) and half.cy == pytest.approx(174.56, abs=1e-12)
    assert half == full.resized(640, 360) == full.scaled(0.5)
    back = half.scaled(2.0)
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(back, name) == pytest.approx(getattr(full, name), abs=1e-9)
    np.testing.assert_allclose(half.K, [[463.585, 0, 325.41], [0, 463.685, 174.56], [0, 0, 1]])
    # a point keeps its position relative to the image edges: (u + 0.5) / W is invariant
    p = np.array([[0.05, -0.03, 0.6]])
    uv_full, uv_half = project_points(p, full)[0], project_points(p, half)[0]
    np.testing.assert_allclose((uv_half + 0.5) * 2.0, uv_full + 0.5, atol=1e-9)
    with pytest.raises(ValueError):
        full.scaled(0.3333)


def test_config_roundtrip_and_validation():
    cfg = CameraConfig(noise="kinect", noise_params={"lateral": False}, renderer="tiny", with_rgb=False)
    d = json.loads(json.dumps(cfg.to_dict()))
    assert CameraConfig.from_dict(d) == cfg
    assert CameraConfig.from_dict(CameraConfig().to_dict()) == CameraConfig()
    with pytest.raises(ValueError):
        CameraConfig(noise="sonar")
    with pytest.raises(ValueError):
        CameraConfig(noise="d435", noise_params={"no_such_param": 1})
    with pytest.raises(ValueError):
        CameraConfig(renderer="vulkan")
    with pytest.raises(ValueError):
        CameraConfig(position_m=(0, 0, 1), target_m=(0, 0, 0), up=(0, 0, 1))
    with pytest.raises(ValueError):
        CameraConfig(near_m=1.0, far_m=0.5)


def test_look_at_is_opencv():
    T = look_at((0.7, 0.0, 0.6), (0.5, 0.0, 0.0), up=(-1.0, 0.0, 0.0))
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    fwd = np.array([-0.2, 0.0, -0.6]) / np.linalg.norm([-0.2, 0.0, -0.6])
    np.testing.assert_allclose(R[:, 2], fwd, atol=1e-12)  # z = optical axis towards the target
    assert R[:, 1] @ np.array([-1.0, 0.0, 0.0]) < 0  # y = image down, opposite to up
    # target projects onto the principal point
    uv = project_points(points_world_to_cam([[0.5, 0.0, 0.0]], T), SMALL)[0]
    np.testing.assert_allclose(uv, (SMALL.cx, SMALL.cy), atol=1e-9)


def test_default_pose_sees_tilted_workspace():
    cfg = CameraConfig()
    T = cfg.T_world_cam
    dist = np.linalg.norm(np.subtract(cfg.position_m, cfg.target_m))
    assert 0.5 <= dist <= 0.7
    tilt = np.degrees(np.arccos(-T[2, 2]))
    assert 5.0 < tilt < 35.0  # not exactly top-down
    intr = cfg.intrinsics
    corners = [(0.5 + dx, dy, z) for dx in (-0.15, 0.15) for dy in (-0.15, 0.15) for z in (0.0, 0.1)]
    uv = project_points(points_world_to_cam(corners, T), intr)
    assert np.all(uv[:, 0] > 10) and np.all(uv[:, 0] < intr.width - 10)
    assert np.all(uv[:, 1] > 10) and np.all(uv[:, 1] < intr.height - 10)
    # workspace centre is a parameter
    pos, target, _ = workspace_camera_pose((0.4, 0.1, 0.05))
    assert target == (0.4, 0.1, 0.05)
    assert CameraConfig.for_workspace((0.4, 0.1, 0.05)).position_m == pos


def test_linearize_depth():
    near, far = 0.1, 2.0
    z = np.array([0.1, 0.5, 1.0, 2.0])
    z_ndc = ((far + near) - 2 * far * near / z) / (far - near)
    np.testing.assert_allclose(linearize_depth((z_ndc + 1) / 2, near, far), z, rtol=1e-12)


# ----------------------------------------------------------------------------- rendering


@pytest.mark.parametrize("renderer", ["tiny", "egl"])
def test_projection_matches_intrinsics_subpixel(worlds, renderer):
    """A plate whose edges project to known fractional pixels covers exactly the predicted pixel centres."""
    clean_world = fresh_world(worlds, renderer)
    cam = Camera(clean_world, CameraConfig(intrinsics=SMALL, renderer=renderer, noise="none"))
    T = cam.T_world_cam
    # off-centre rectangles, edges 0.25 px from pixel centres (a 0.5 px error would flip whole rows/columns)
    rects = [((40.25, 90.75), (20.75, 50.25)), ((200.75, 260.25), (110.25, 160.75))]
    bodies = [add_camera_aligned_plate(clean_world, T, SMALL, 0.45, ur, vr) for ur, vr in rects]
    frame = cam.render()
    assert frame.renderer == renderer
    for body, ((u0, u1), (v0, v1)) in zip(bodies, rects):
        mask = frame.segmentation == body
        expected = np.zeros(SMALL.shape, bool)
        expected[int(np.ceil(v0)):int(np.floor(v1)) + 1, int(np.ceil(u0)):int(np.floor(u1)) + 1] = True
        assert np.count_nonzero(mask ^ expected) <= 2, renderer
        vv, uu = np.nonzero(mask)
        ev, eu = np.nonzero(expected)
        assert abs(uu.mean() - eu.mean()) < 0.1 and abs(vv.mean() - ev.mean()) < 0.1
        assert abs(uu.mean() - (u0 + u1) / 2) < 0.5 and abs(vv.mean() - (v0 + v1) / 2) < 0.5
        np.testing.assert_allclose(frame.depth_clean_m[mask], 0.45, atol=5e-4)


@pytest.mark.parametrize("renderer", ["tiny", "egl"])
def test_small_sphere_centroid(worlds, renderer):
    clean_world = fresh_world(worlds, renderer)
    cam = Camera(clean_world, CameraConfig(intrinsics=SMALL, renderer=renderer, noise="none"))
    centre_world = np.array([0.42, 0.07, 0.03])
    vs = clean_world.pb.createVisualShape(clean_world.pb.GEOM_SPHERE, radius=0.015)
    body = clean_world.pb.createMultiBody(0, -1, vs, basePosition=list(centre_world))
    frame = cam.render()
    vv, uu = np.nonzero(frame.segmentation == body)
    assert len(uu) > 30
    uv = project_points(points_world_to_cam([centre_world], cam.T_world_cam), SMALL)[0]
    assert abs(uu.mean() - uv[0]) < 0.5 and abs(vv.mean() - uv[1]) < 0.5


@pytest.mark.parametrize("renderer", ["tiny", "egl"])
def test_clean_depth_of_plane_at_known_distance(worlds, renderer):
    clean_world = fresh_world(worlds, renderer)
    cam = Camera(clean_world, CameraConfig(intrinsics=SMALL, renderer=renderer, noise="none"))
    T_cam_plane = np.eye(4)
    T_cam_plane[:3, 3] = (0.0, 0.0, 0.5 + 0.005)
    add_box(clean_world, cam.T_world_cam @ T_cam_plane, (1.0, 1.0, 0.005))  # front face at z = 0.5
    frame = cam.render()
    assert np.all(frame.depth_clean_m > 0)
    assert np.max(np.abs(frame.depth_clean_m - 0.5)) < 5e-4
    np.testing.assert_array_equal(frame.depth_m, frame.depth_clean_m)  # noise "none"


def test_point_cloud_of_table_lands_on_table(worlds):
    clean_world = fresh_world(worlds, "any")
    table = add_table(clean_world, top_z=0.0)
    cam = Camera(clean_world, CameraConfig(intrinsics=SMALL, noise="none"))
    frame = cam.render()
    pts, labels = frame.point_cloud(frame="world", clean=True)
    assert len(pts) == SMALL.width * SMALL.height  # the table fills the view
    assert np.all(labels == table)
    assert np.max(np.abs(pts[:, 2])) < 1e-3
    assert -0.2 < pts[:, 0].min() < 0.3 < 0.7 < pts[:, 0].max() < 1.0
    cam_pts, _ = frame.point_cloud(frame="camera", clean=True)
    np.testing.assert_allclose(points_cam_to_world(cam_pts, frame.T_world_cam), pts, atol=1e-12)
    # invalid pixels are dropped, labels follow their pixels
    depth = frame.depth_clean_m.copy()
    depth[:10] = 0
    p2, pix = depth_to_points_cam(depth, SMALL)
    assert len(p2) == SMALL.width * (SMALL.height - 10) and pix[:, 1].min() == 10


def test_frame_fields_flags_and_noise_determinism(worlds):
    clean_world = fresh_world(worlds, "any")
    table = add_table(clean_world)
    box = add_box(clean_world, np.array([[1, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 0.03], [0, 0, 0, 1.0]]),
                  (0.03, 0.03, 0.03))
    cam = Camera(clean_world, CameraConfig(intrinsics=SMALL))
    f1 = cam.render(np.random.default_rng(7))
    f2 = cam.render(np.random.default_rng(7))
    f3 = cam.render(np.random.default_rng(8))
    assert f1.depth_m.dtype == np.float32 and f1.depth_m.shape == SMALL.shape
    assert f1.rgb.dtype == np.uint8 and f1.rgb.shape == (*SMALL.shape, 3)
    assert f1.segmentation.dtype == np.int32 and set(np.unique(f1.segmentation)) == {table, box}
    assert f1.noise == "d435" and f1.renderer in ("egl", "tiny") and f1.render_time_s > 0
    np.testing.assert_array_equal(f1.depth_m, f2.depth_m)
    assert not np.array_equal(f1.depth_m, f3.depth_m)
    assert np.any(f1.depth_m == 0)  # holes (box edges, shadow)
    pts, labels = f1.point_cloud("world")
    assert len(pts) == np.count_nonzero(f1.depth_m) and set(np.unique(labels)) == {table, box}
    with pytest.raises(TypeError):
        cam.render(None)  # a noisy model needs an rng
    bare = Camera(clean_world, CameraConfig(intrinsics=SMALL, with_rgb=False, with_segmentation=False,
                                            noise="none"))
    f = bare.render()
    assert f.rgb is None and f.segmentation is None
    assert f.point_cloud()[1] is None


def test_rendered_plane_d435_noise_matches_formula(worlds):
    clean_world = fresh_world(worlds, "any")
    cam = Camera(clean_world, CameraConfig(intrinsics=SMALL, noise_params=dict(quantisation_m=0.0)))
    T_cam_plane = np.eye(4)
    T_cam_plane[:3, 3] = (0.0, 0.0, 0.5 + 0.005)
    add_box(clean_world, cam.T_world_cam @ T_cam_plane, (1.0, 1.0, 0.005))
    frame = cam.render(np.random.default_rng(0))
    valid = frame.depth_m > 0
    assert valid.mean() > 0.99
    err = (frame.depth_m - frame.depth_clean_m)[valid]
    assert np.std(err) == pytest.approx(d435_axial_sigma_m(0.5), rel=0.15)


def test_renderer_decided_once_per_world(worlds, monkeypatch):
    calls = []

    def counting(real):
        def wrapper(*args, **kwargs):
            calls.append(args)
            return real(*args, **kwargs)
        return wrapper

    # an empty World whose first camera asks for "auto" gets EGL unless another live World of
    # this process holds the plugin (its state is process-wide), here the module's EGL World
    with World() as w:
        monkeypatch.setattr(w.pb, "loadPlugin", counting(w.pb.loadPlugin), raising=False)
        assert renderer_state(w) is None
        c1 = Camera(w, CameraConfig(intrinsics=SMALL, renderer="auto"))
        c2 = Camera(w, CameraConfig(intrinsics=SMALL, renderer="auto"))
        assert c1.renderer == c2.renderer == renderer_state(w).name
        if "egl" in worlds:
            assert c1.renderer == "tiny" and "another live World" in renderer_state(w).reason
            assert calls == []
        else:
            assert len(calls) <= 1
        with pytest.raises(RuntimeError):  # PyBullet cannot mix renderers in one client
            Camera(w, CameraConfig(intrinsics=SMALL, renderer="tiny" if c1.renderer == "egl" else "egl"))
        w.reset()  # the decision survives a reset
        assert Camera(w, CameraConfig(intrinsics=SMALL)).renderer == c1.renderer
    if "egl" in worlds:  # the plugin is loaded once per World, and never twice
        w = fresh_world(worlds, "egl")
        assert renderer_state(w).plugin_id >= 0
        monkeypatch.setattr(w.pb, "loadPlugin", counting(w.pb.loadPlugin), raising=False)
        for renderer in ("auto", "egl", "auto"):
            assert Camera(w, CameraConfig(intrinsics=SMALL, renderer=renderer)).renderer == "egl"
        assert calls == []
        with pytest.raises(RuntimeError):
            Camera(w, CameraConfig(intrinsics=SMALL, renderer="tiny"))
    with World() as w:  # EGL would not see bodies that exist before it loads: never load it then
        add_table(w)
        cam = Camera(w, CameraConfig(intrinsics=SMALL, renderer="auto", noise="none"))
        assert cam.renderer == "tiny" and "bodies" in renderer_state(w).reason
        assert np.all(cam.render().depth_m > 0)  # the table is visible
    with World() as w:
        add_table(w)
        with pytest.raises(RuntimeError):
            Camera(w, CameraConfig(intrinsics=SMALL, renderer="egl"))
    monkeypatch.setenv("SBGRASP_DISABLE_EGL", "1")
    with World() as w:
        assert Camera(w, CameraConfig(intrinsics=SMALL, renderer="auto")).renderer == "tiny"
        assert "SBGRASP_DISABLE_EGL" in renderer_state(w).reason


def _agreement_scene(world) -> None:
    add_table(world)
    for i, (x, y, h) in enumerate([(0.45, -0.08, 0.04), (0.55, 0.06, 0.025), (0.5, 0.0, 0.06)]):
        T = np.eye(4)
        c, s = np.cos(0.4 * i), np.sin(0.4 * i)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:3, 3] = (x, y, h)
        add_box(world, T, (0.03, 0.02, h))


def test_egl_and_tiny_depth_agree(worlds):
    w_egl, w_tiny = fresh_world(worlds, "egl"), fresh_world(worlds, "tiny")
    intr = d435_640x360().scaled(0.5)  # 320x180
    frames = {}
    for name, w in (("egl", w_egl), ("tiny", w_tiny)):
        _agreement_scene(w)
        frames[name] = Camera(w, CameraConfig(intrinsics=intr, renderer=name, noise="none")).render()
        assert frames[name].renderer == name
    de, dt = frames["egl"].depth_clean_m, frames["tiny"].depth_clean_m
    both = (de > 0) & (dt > 0)
    assert both.mean() > 0.99
    assert np.median(np.abs(de[both] - dt[both])) < 1e-3
    assert np.mean(np.abs(de[both] - dt[both]) < 2e-3) > 0.97  # only edge pixels differ
    assert np.mean(frames["egl"].segmentation == frames["tiny"].segmentation) > 0.98

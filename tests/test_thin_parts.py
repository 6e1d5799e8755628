"""Thin parts (a key lying flat, 3 mm): found under the table noise, grasped from straight above."""

from __future__ import annotations

import numpy as np
import pytest

TABLE_Z = 0.0
NOISE_M = 0.0013  # the d435 model's table noise at the cell's camera distance (measured: 1.31-1.32 mm)


def _camera():
    """A world-from-camera pose looking down at the table from 0.6 m, tilted 25 degrees (OpenCV frame)."""
    tilt = np.deg2rad(25.0)
    z_cam = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])       # optical axis, world frame
    x_cam = np.array([0.0, -1.0, 0.0])
    y_cam = np.cross(z_cam, x_cam)
    T = np.eye(4)
    T[:3, :3] = np.stack([x_cam, y_cam, z_cam], axis=1)
    T[:3, 3] = (0.25, 0.0, 0.55)
    return T


def _inp(T):
    from sbgrasp.detectors.base import DetectorInput

    return DetectorInput(depth_m=np.zeros((2, 2)), intrinsics=np.eye(3), T_world_cam=T,
                         workspace_min_m=(0.3, -0.2, TABLE_Z), workspace_max_m=(0.7, 0.2, 0.35))


def _scene(rng, key_centre=(0.5, 0.0), key_yaw=0.3, box=True):
    """World points: a noisy table over the workspace, a 60 x 25 x 3 mm key (its top, noisy), and
    a 5 cm box whose wall and foot stand beside it. Returns (points, is_key, is_box_cell_region)."""
    spacing = 0.0013                                  # ~590 k points / m^2, the cell's density
    xs = np.arange(0.3, 0.7, spacing)
    ys = np.arange(-0.2, 0.2, spacing)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    xy = np.stack([X.ravel(), Y.ravel()], axis=1)
    c, s = np.cos(key_yaw), np.sin(key_yaw)
    local = (xy - key_centre) @ np.array([[c, -s], [s, c]])
    on_key = (np.abs(local[:, 0]) < 0.03) & (np.abs(local[:, 1]) < 0.0125)
    z = np.where(on_key, 0.003, 0.0) + rng.normal(0.0, NOISE_M, len(xy))
    pts = np.column_stack([xy, TABLE_Z + z])
    near_box = np.zeros(len(pts), dtype=bool)
    if box:
        # a wall at x = 0.62 (seen edge-on from above: points from the table up to 5 cm) and its foot
        wall_y = np.arange(-0.05, 0.05, spacing)
        wall_z = np.arange(0.0, 0.05, spacing)
        WY, WZ = np.meshgrid(wall_y, wall_z, indexing="ij")
        wall = np.column_stack([np.full(WY.size, 0.62), WY.ravel(), WZ.ravel()])
        pts = np.concatenate([pts, wall])
        on_key = np.concatenate([on_key, np.zeros(len(wall), dtype=bool)])
        near_box = np.abs(pts[:, 0] - 0.62) < 0.004
        near_box &= np.abs(pts[:, 1]) < 0.05
    return pts, on_key, near_box


def test_thin_part_mask_finds_a_flat_key_under_the_table_noise_but_not_the_table_or_a_foot():
    from sbgrasp.detectors.learned import FG_HEIGHT_M, TABLE_BAND_M, thin_part_mask

    rng = np.random.default_rng(0)
    pts, on_key, near_box = _scene(rng)
    # single points cannot tell the key from the table: most of its top lies inside the table band
    assert (pts[on_key, 2] < TABLE_Z + TABLE_BAND_M).mean() > 0.7
    assert (pts[~on_key & ~near_box, 2] > TABLE_Z + 0.002).sum() > 1000
    thin = thin_part_mask(pts, TABLE_Z, FG_HEIGHT_M)
    assert thin[on_key].mean() > 0.6                   # the key's interior cells (its rim cells are mixed)
    assert thin[~on_key & ~near_box].sum() < 0.002 * (~on_key).sum()  # table: edge cells of the key only
    assert not thin[near_box].any()                    # the box's foot: its cells hold points above 1 cm
    # nothing thin on a bare noisy table
    bare, _, _ = _scene(np.random.default_rng(1), box=False, key_centre=(5.0, 5.0))
    assert not thin_part_mask(bare, TABLE_Z, FG_HEIGHT_M).any()


def _row(T, point_world, approach_world, angle=0.0, width=0.06, depth=0.02):
    from sbgrasp.grasp import rotation_from_approach

    R_world = rotation_from_approach(np.asarray(approach_world, float)[None], np.array([angle]))[0]
    g = np.zeros(17)
    g[0], g[1], g[2], g[3] = 0.7, width, 0.02, depth
    g[4:13] = (T[:3, :3].T @ R_world).reshape(-1)
    g[13:16] = T[:3, :3].T @ (np.asarray(point_world, float) - T[:3, 3])
    return g


def test_fit_above_table_lifts_a_thin_part_grasp_instead_of_dropping_it():
    from sbgrasp.detectors.learned import MIN_DEPTH_M, TABLE_CLEARANCE_M, fit_above_table
    from sbgrasp.geometry.collision import plane_clearance

    T = _camera()
    inp = _inp(T)
    g = np.stack([_row(T, (0.5, 0.0, 0.003), (0, 0, -1)),          # on a key's top: tips 17 mm into the table
                  _row(T, (0.5, 0.0, 0.003), (0, 0, -1)),
                  _row(T, (0.5, 0.0, 0.03), (0, 0, -1))])           # clear of the table: untouched
    out, ok = fit_above_table(g, inp, lift=np.array([True, False, True]))
    assert ok.tolist() == [True, False, True]          # without the lift the key grasp is dropped (as before)
    assert out[0, 3] == pytest.approx(MIN_DEPTH_M)
    np.testing.assert_array_equal(out[2], g[2])
    np.testing.assert_array_equal(out[0, 4:13], g[0, 4:13])  # the same hand, moved back along its approach
    R = T[:3, :3][None] @ out[:1, 4:13].reshape(-1, 3, 3)
    t = out[:1, 13:16] @ T[:3, :3].T + T[:3, 3]
    assert plane_clearance(R, t, out[:1, 1], out[:1, 3], (0, 0, 1), TABLE_Z)[0] == pytest.approx(TABLE_CLEARANCE_M)
    tip = t[0] + out[0, 3] * R[0][:, 0]
    assert tip == pytest.approx([0.5, 0.0, TABLE_Z + TABLE_CLEARANCE_M], abs=1e-9)
    _, ok_plain = fit_above_table(g, inp)            # lift off by default: the old behaviour
    assert ok_plain.tolist() == [False, False, True]


def test_thin_part_grasps_come_from_straight_above_across_the_narrow_side():
    from sbgrasp.detectors.learned import FIT_CLEARANCE_M, _world_grasps, thin_part_grasps
    from sbgrasp.nn.collision import JawFit

    rng = np.random.default_rng(2)
    yaw = 0.3
    pts, on_key, _ = _scene(rng, key_yaw=yaw, box=False)
    T = _camera()
    inp = _inp(T)
    keep = pts[:, 2] > TABLE_Z + 0.004
    keep |= on_key                                     # the CD cloud: above the band, and the thin part
    cloud_cam = (pts[keep] - T[:3, 3]) @ T[:3, :3]
    long_axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    # tilted 20 degrees, closing along the key's length (the network's guess on a flat key)
    tilt = np.deg2rad(20.0)
    a = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])
    rows = []
    for angle in np.linspace(0, np.pi, 7, endpoint=False):
        rows.append(_row(T, (0.5, 0.0, 0.003), a, angle=angle))
    g = np.stack(rows)
    out = thin_part_grasps(g, inp, JawFit(cloud_cam))
    _, R, t = _world_grasps(out, inp)
    np.testing.assert_allclose(R[:, :, 0], np.tile([0.0, 0.0, -1.0], (len(g), 1)), atol=1e-9)  # straight down
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    assert np.all(np.abs(R[:, :, 1] @ long_axis) < np.sin(np.deg2rad(16)))   # closing across the key
    # the 25 mm width + 2 clearances (a few noisy table points above the band widen it), not the 60 mm length
    assert np.all(out[:, 1] >= 0.025 + 2 * FIT_CLEARANCE_M - 0.002) and np.all(out[:, 1] < 0.06)
    np.testing.assert_allclose(t, np.tile([0.5, 0.0, 0.003], (len(g), 1)), atol=1e-9)  # point kept (fit centres later)
    np.testing.assert_array_equal(out[:, [0, 2, 3]], g[:, [0, 2, 3]])


@pytest.fixture(scope="module")
def flat_key():
    """A rendered observation of the key lying flat (its first resting pose), alone on the table."""
    import gymnasium

    import sbgrasp  # noqa: F401  (registers the envs)
    from sbgrasp.detectors.base import DetectorInput

    env = gymnasium.make("sbgrasp/IsolatedGrasp-v0")
    try:
        obs, _ = env.reset(seed=3, options={"object": "key", "pose_index": 0})
        lo, hi = env.unwrapped.workspace_box()
        key = env.unwrapped.grasp_cell.privileged_objects()[0]
        assert key.name == "key" and abs(float(np.asarray(key.T_world_obj)[2, 2])) > 0.99  # lying flat
        return DetectorInput.from_observation(obs, workspace_min_m=lo, workspace_max_m=hi), key
    finally:
        env.close()


def test_shipped_baseline_grasps_a_flat_key_from_above_only_with_thin_parts(flat_key):
    """Before thin parts every learned detector returned nothing on a flat key (6 of 9 isolated
    key trials ``no_grasp``); now its best grasps come straight down, fingertips just above the
    table, centred on the key and across it, with the can steps off (the thin-part step alone) and
    with the shipped can steps, whose hands moved onto the key become thin-part grasps
    (``thin_part_precedence``); without that precedence the moved hands closed along the key."""
    from sbgrasp.detectors.learned import CAN_STEPS_OFF, TABLE_CLEARANCE_M, _world_grasps
    from sbgrasp.detectors.registry import load_detector

    inp, key = flat_key
    centre = np.asarray(key.T_world_obj)[:3, 3]
    assert len(load_detector("baseline", thin_parts=False, **CAN_STEPS_OFF).detect(inp)) == 0
    for kwargs in (CAN_STEPS_OFF, {}):
        det = load_detector("baseline", **kwargs)
        g = det.detect(inp)
        assert len(g) >= 5 and det.inner.last_counts["thin"] > 0
        top = g[:5]
        _, R, t = _world_grasps(top, inp)
        np.testing.assert_allclose(R[:, :, 0], np.tile([0.0, 0.0, -1.0], (len(top), 1)), atol=1e-9)
        tips = t + top[:, 3:4] * R[:, :, 0]
        np.testing.assert_allclose(tips[:, 2], inp.workspace_min_m[2] + TABLE_CLEARANCE_M, atol=1e-6)
        assert np.all(np.linalg.norm(t[:, :2] - centre[:2], axis=1) < 0.035)   # on the key (60 x 25 mm)
        assert np.all(top[:, 1] < 0.06)                                           # across it, not along
    along = load_detector("baseline", thin_part_precedence=False).detect(inp)[:5]
    assert np.any(along[:, 1] > 0.06)


def test_thin_parts_place_the_crop_only_where_nothing_taller_stands():
    from sbgrasp.detectors.learned import FG_HEIGHT_M, MARGIN_M, _workspace_masks

    T = _camera()
    inp = _inp(T)
    for box in (False, True):
        pts, on_key, _ = _scene(np.random.default_rng(3), box=box)
        cam = (pts - T[:3, 3]) @ T[:3, :3]
        world, in_ws, keep, thin = _workspace_masks(inp, cam, FG_HEIGHT_M, MARGIN_M, thin_parts=True)
        _, _, keep_plain, thin_plain = _workspace_masks(inp, cam, FG_HEIGHT_M, MARGIN_M, thin_parts=False)
        assert thin[on_key].mean() > 0.6 and not thin_plain.any()
        if box:   # the box is the foreground: the crop is the one without thin parts, to the point
            np.testing.assert_array_equal(keep, keep_plain)
        else:     # the key alone: the crop is the key's box + margin, not the whole workspace
            assert keep_plain.sum() > 0.9 * in_ws.sum()
            kxy = world[on_key, :2]
            inside = np.all((world[:, :2] >= kxy.min(0) - MARGIN_M - 0.01) & (world[:, :2] <= kxy.max(0) + MARGIN_M + 0.01), axis=1)
            assert keep.sum() < 0.1 * in_ws.sum() and np.all(inside[keep]) and keep[on_key].mean() > 0.95

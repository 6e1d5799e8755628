"""Centring the closing line (``centre_closing``): an off-centre chord across a can becomes a line
through its axis, and the jaw fit then opens past the whole diameter."""

from __future__ import annotations

import numpy as np
import pytest

RADIUS_M = 0.0345   # the tomato soup can's 69 mm
HEIGHT_M = 0.10


def _can(spacing=0.002):
    """World = camera frame points (metres) of an upright can on the table ``z = 0``, axis at the
    origin: the top disc and the half of the side wall that faces ``-y`` (what a camera on that side
    sees), on a ``spacing`` grid."""
    xs = np.arange(-RADIUS_M, RADIUS_M + 1e-9, spacing)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    disc = np.hypot(X, Y) <= RADIUS_M
    top = np.column_stack([X[disc], Y[disc], np.full(int(disc.sum()), HEIGHT_M)])
    phi = np.arange(np.pi, 2 * np.pi, spacing / RADIUS_M)
    zs = np.arange(0.01, HEIGHT_M, spacing)
    P, Z = np.meshgrid(phi, zs, indexing="ij")
    wall = np.column_stack([RADIUS_M * np.cos(P.ravel()), RADIUS_M * np.sin(P.ravel()), Z.ravel()])
    return np.concatenate([top, wall])


def _top_down_grasp(y_offset_m, width_m=0.05, depth_m=0.02):
    """A grasp from straight above (approach -z) closing along x, its point on the top disc
    ``y_offset_m`` from the axis (a chord of the can when not 0)."""
    from sbgrasp.grasp import DEPTH, HEIGHT, ROT, TRANS, WIDTH

    x = np.array([0.0, 0.0, -1.0])   # approach
    y = np.array([1.0, 0.0, 0.0])    # closing axis
    R = np.stack([x, y, np.cross(x, y)], axis=1)
    g = np.zeros((1, 17))
    g[0, 0], g[0, WIDTH], g[0, HEIGHT], g[0, DEPTH] = 0.5, width_m, 0.02, depth_m
    g[0, ROT] = R.reshape(9)
    g[0, TRANS] = (0.01, y_offset_m, HEIGHT_M)
    g[0, 16] = -1
    return g


def _line_offset(g):
    """Distance (m) from the can's axis (the world z axis) to the grasp's closing line, in xy."""
    from sbgrasp.grasp import ROT, TRANS

    t = g[0, TRANS]
    y = g[0, ROT].reshape(3, 3)[:, 1]
    yh = y[:2] / np.linalg.norm(y[:2])
    return abs(t[0] * yh[1] - t[1] * yh[0])


@pytest.mark.parametrize("y_offset_m", [0.02, -0.025, 0.03])
def test_centring_moves_an_off_centre_chord_onto_the_can_axis_and_the_fit_covers_the_diameter(y_offset_m):
    from sbgrasp.detectors.learned import FIT_CLEARANCE_M, centre_closing_lines
    from sbgrasp.grasp import WIDTH
    from sbgrasp.nn.collision import JawFit

    fitter = JawFit(_can())
    g = _top_down_grasp(y_offset_m)
    without = fitter.fit(g, clearance_m=FIT_CLEARANCE_M, center=True)
    # without the step the jaw fit only centres along the closing axis: the chord stays off the axis
    # and opens for the chord, narrower than the can
    assert _line_offset(without) > 0.015
    assert without[0, WIDTH] < 2 * RADIUS_M + 2 * FIT_CLEARANCE_M - 0.005
    fitted, shift, _ = centre_closing_lines(g, fitter.points, clearance_m=FIT_CLEARANCE_M)
    assert abs(abs(shift[0]) - abs(y_offset_m)) < 0.004
    assert _line_offset(fitted) < 0.003                       # through the axis, within a few mm
    width = fitted[0, WIDTH]
    assert 2 * RADIUS_M + 2 * FIT_CLEARANCE_M - 0.004 <= width <= 2 * RADIUS_M + 2 * FIT_CLEARANCE_M + 0.004
    # approach, closing axis, depth and score are the candidate's
    np.testing.assert_allclose(fitted[0, 4:13], g[0, 4:13])
    assert fitted[0, 3] == g[0, 3] and fitted[0, 0] == g[0, 0]


def test_centring_leaves_a_line_through_the_axis_and_a_box_face_where_they_are():
    from sbgrasp.detectors.learned import centre_closing_lines

    # on the axis already: no move
    _, shift, _ = centre_closing_lines(_top_down_grasp(0.0), _can())
    assert abs(shift[0]) <= 0.002
    # a box wider (along the line's normal) than the search: every offset spans the same, no move
    xs = np.arange(-0.03, 0.03 + 1e-9, 0.002)
    ys = np.arange(-0.15, 0.15 + 1e-9, 0.002)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    box = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, HEIGHT_M)])
    _, shift, _ = centre_closing_lines(_top_down_grasp(0.01), box)
    assert abs(shift[0]) <= 0.002
    # nothing in reach: unchanged
    g = _top_down_grasp(0.0)
    moved, shift, _ = centre_closing_lines(g, _can() + np.array([0.5, 0.0, 0.0]))
    assert shift[0] == 0.0 and np.array_equal(moved, g)


def test_a_can_wider_than_the_stroke_is_reported_for_rejection():
    from sbgrasp.detectors.learned import CENTRE_MIN_CLEARANCE_M, centre_closing_lines
    from sbgrasp.grasp import MAX_WIDTH_M

    _, _, widest = centre_closing_lines(_top_down_grasp(0.02), _can())
    assert abs(widest[0] - 2 * RADIUS_M) < 0.003                     # the diameter, measured on the axis
    wide = _can() * np.array([1.4, 1.4, 1.0])                          # a 97 mm can
    _, _, widest = centre_closing_lines(_top_down_grasp(0.02), wide)
    assert widest[0] > MAX_WIDTH_M - 2 * CENTRE_MIN_CLEARANCE_M       # the detector drops it


def _inp():
    from sbgrasp.detectors.base import DetectorInput

    return DetectorInput(depth_m=np.zeros((2, 2)), intrinsics=np.eye(3), T_world_cam=np.eye(4),
                         workspace_min_m=(-0.2, -0.2, 0.0), workspace_max_m=(0.2, 0.2, 0.35))


def test_snap_upright_makes_a_nearly_vertical_hand_vertical_with_a_level_closing_axis():
    from sbgrasp.detectors.learned import snap_upright
    from sbgrasp.grasp import ROT, rotation_from_approach

    g = np.repeat(_top_down_grasp(0.0), 2, axis=0)
    tilted = np.array([np.sin(np.deg2rad(6.6)), 0.0, -np.cos(np.deg2rad(6.6))])    # the network's most upright view
    g[0, ROT] = rotation_from_approach(tilted[None], 0.3)[0].reshape(9)
    g[1, ROT] = rotation_from_approach(np.array([[np.sin(0.5), 0.0, -np.cos(0.5)]]), 0.3)[0].reshape(9)
    out, snapped = snap_upright(g, _inp(), 10.0)                       # world = camera frame here
    assert snapped.tolist() == [True, False]
    R = out[0, ROT].reshape(3, 3)
    np.testing.assert_allclose(R[:, 0], [0.0, 0.0, -1.0], atol=1e-12)
    assert abs(R[2, 1]) < 1e-12 and abs(np.linalg.det(R) - 1.0) < 1e-9
    y0 = g[0, ROT].reshape(3, 3)[:2, 1]
    assert np.dot(R[:2, 1], y0 / np.linalg.norm(y0)) > 0.999       # the same closing direction, made level
    np.testing.assert_array_equal(out[1], g[1])                        # 29 degrees off vertical: kept
    np.testing.assert_array_equal(out[0, 13:16], g[0, 13:16])


def test_anchor_to_top_lifts_a_grasp_point_on_the_side_of_a_can_to_its_top():
    from sbgrasp.detectors.learned import anchor_to_top
    from sbgrasp.grasp import MAX_DEPTH_M, TRANS, WIDTH
    from sbgrasp.nn.collision import FINGER_LENGTH_M

    g = _top_down_grasp(0.0, width_m=0.09, depth_m=0.03)
    g[0, TRANS] = (0.0, 0.0, HEIGHT_M - 0.04)        # a point 4 cm below the top: the palm would land on it
    out, rise = anchor_to_top(g, _can())
    assert abs(rise[0] - 0.04) < 0.0021              # back to the top disc (2 mm grid)
    assert abs(out[0, 15] - HEIGHT_M) < 0.0021
    assert out[0, 3] == MAX_DEPTH_M                  # fingertips 4 cm below the top (were 1 cm)
    assert out[0, WIDTH] == g[0, WIDTH]
    assert FINGER_LENGTH_M - out[0, 3] >= 0.02 - 1e-12  # the palm clears the top by 2 cm
    # a grasp point already on the top stays
    out, rise = anchor_to_top(_top_down_grasp(0.0, width_m=0.09), _can())
    assert rise[0] == 0.0


def test_a_stray_point_beyond_a_gap_neither_widens_the_opening_nor_moves_it():
    """A 16 mm dice and one table-noise point 4 cm along the closing line: the jaws stay on the dice."""
    from sbgrasp.detectors.learned import FIT_CLEARANCE_M, centre_closing_lines
    from sbgrasp.grasp import TRANS, WIDTH

    xs = np.arange(-0.008, 0.008 + 1e-9, 0.002)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    dice = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, 0.016)])
    stray = np.array([[0.04, 0.0, 0.005]])
    g = _top_down_grasp(0.0, width_m=0.03, depth_m=0.012)
    g[0, TRANS] = (0.0, 0.0, 0.016)
    out, _, _ = centre_closing_lines(g, np.concatenate([dice, stray]), clearance_m=FIT_CLEARANCE_M)
    assert abs(out[0, WIDTH] - (0.016 + 2 * FIT_CLEARANCE_M)) < 0.0025
    assert np.abs(out[0, 13:16] - g[0, 13:16]).max() < 0.002


def test_deep_anchor_puts_the_fingertips_4_cm_below_the_top_and_never_deeper():
    from sbgrasp.detectors.learned import anchor_to_top
    from sbgrasp.grasp import DEPTH, MAX_DEPTH_M, TRANS

    low = _top_down_grasp(0.0, width_m=0.09, depth_m=0.01)
    low[0, TRANS] = (0.0, 0.0, HEIGHT_M - 0.03)       # on the side wall, 3 cm below the top
    high = _top_down_grasp(0.0, width_m=0.09, depth_m=0.03)
    high[0, TRANS] = (0.0, 0.0, HEIGHT_M + 0.01)      # 1 cm above the top disc
    out, rise = anchor_to_top(np.concatenate([low, high]), _can(), deep=True)
    np.testing.assert_allclose(out[:, DEPTH], MAX_DEPTH_M)
    np.testing.assert_allclose(out[:, 15], HEIGHT_M, atol=0.0021)
    assert rise[0] > 0.0 and rise[1] < 0.0            # back along the approach, and forward onto the top


def _box_top(length_m, width_m, spacing=0.002):
    """World = camera frame points of a box's top face at ``HEIGHT_M``: ``length_m`` along x,
    ``width_m`` along y, centred on the origin."""
    xs = np.arange(-length_m / 2, length_m / 2 + 1e-9, spacing)
    ys = np.arange(-width_m / 2, width_m / 2 + 1e-9, spacing)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    return np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, HEIGHT_M)])


def test_narrow_way_turns_a_hand_closing_along_a_box_to_close_across_it():
    from sbgrasp.detectors.learned import FIT_CLEARANCE_M, narrow_way_grasps
    from sbgrasp.grasp import ROT, TRANS, WIDTH
    from sbgrasp.nn.collision import JawFit

    fitter = JawFit(_box_top(0.076, 0.036))       # 76 x 36 mm: along x the hand opens 96 mm
    g = fitter.fit(np.repeat(_top_down_grasp(0.0, width_m=0.1), 3, axis=0), clearance_m=FIT_CLEARANCE_M, center=True)
    assert abs(g[0, WIDTH] - (0.076 + 2 * FIT_CLEARANCE_M)) < 0.003
    before = g.copy()
    eligible = np.array([True, False, True])
    too_wide = np.zeros(3, dtype=bool)
    g[2, WIDTH] = 0.06                            # narrower than the rule's 70 mm: left as it is
    before[2] = g[2]
    turned = narrow_way_grasps(g, _inp(), fitter, eligible, too_wide)
    assert turned.tolist() == [True, False, False]
    R = g[0, ROT].reshape(3, 3)
    np.testing.assert_allclose(R[:, 0], [0.0, 0.0, -1.0], atol=1e-12)      # still straight down
    assert abs(R[0, 1]) < np.sin(np.deg2rad(16))                           # closing along y: across the box
    assert abs(g[0, WIDTH] - (0.036 + 2 * FIT_CLEARANCE_M)) < 0.004
    assert np.hypot(*g[0, TRANS][:2]) < 0.003                              # still over the middle
    np.testing.assert_array_equal(g[1:], before[1:])
    # a hand whose part overfills the stroke along x (a 130 mm box) is turned wherever it then fits
    fitter = JawFit(_box_top(0.13, 0.04))
    g = fitter.fit(_top_down_grasp(0.0, width_m=0.1), clearance_m=FIT_CLEARANCE_M, center=True)
    assert narrow_way_grasps(g, _inp(), fitter, np.array([True]), np.array([True])).tolist() == [True]
    assert g[0, WIDTH] < 0.065


def test_narrow_way_leaves_a_can_and_a_tilted_hand_alone():
    from sbgrasp.detectors.learned import FIT_CLEARANCE_M, narrow_way_grasps
    from sbgrasp.grasp import ROT, rotation_from_approach
    from sbgrasp.nn.collision import JawFit

    fitter = JawFit(_can())                       # a 69 mm can seen from above: every way is as wide
    g = fitter.fit(np.repeat(_top_down_grasp(0.0, width_m=0.1), 2, axis=0), clearance_m=FIT_CLEARANCE_M, center=True)
    g[1, ROT] = rotation_from_approach(np.array([[np.sin(0.3), 0.0, -np.cos(0.3)]]), 0.0)[0].reshape(9)
    before = g.copy()
    assert g[0, 1] >= 0.07
    turned = narrow_way_grasps(g, _inp(), fitter, np.ones(2, dtype=bool), np.zeros(2, dtype=bool))
    assert not turned.any()
    np.testing.assert_array_equal(g, before)
    # a can wider than the stroke every way, flagged too wide by the centring: turned all the same
    # (no longer dropped; the table test and the collision check decide)
    wide = JawFit(_can() * np.array([1.4, 1.4, 1.0]))
    g = wide.fit(_top_down_grasp(0.0, width_m=0.1), clearance_m=FIT_CLEARANCE_M, center=True)
    assert narrow_way_grasps(g, _inp(), wide, np.array([True]), np.array([True])).tolist() == [True]

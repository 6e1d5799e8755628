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
    moved, shift, _ = centre_closing_lines(g, fitter.points)
    assert abs(abs(shift[0]) - abs(y_offset_m)) < 0.004
    fitted = fitter.fit(moved, clearance_m=FIT_CLEARANCE_M, center=True)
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

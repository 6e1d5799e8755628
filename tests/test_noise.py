"""Depth-noise models: statistics against their formulas, holes, determinism (pure numpy, no rendering)."""

from __future__ import annotations

import numpy as np
import pytest

from sbgrasp.sim.camera import CameraIntrinsics, d435_640x360
from sbgrasp.sim.noise import (
    NOISE_MODELS,
    apply_noise,
    d435_axial_sigma_m,
    depth_edges,
    incidence_angle,
    kinect_axial_sigma_m,
    kinect_lateral_sigma_px,
    noise_parameters,
    stereo_shadow_mask,
)

INTR = d435_640x360()  # 640x360, fx 463.6
SMALL = CameraIntrinsics(width=160, height=120, fx=120.0, fy=120.0, cx=79.5, cy=59.5)
D435_CLEAN = dict(edge_hole_prob=0.0, grazing_deg=90.0, shadow=False, dropout_prob=0.0, quantisation_m=0.0)


def flat(z, intr=INTR):
    return np.full(intr.shape, z, dtype=np.float32)


def tilted_plane(intr, z0, angle_deg):
    """Depth of a plane through (0, 0, z0) rotated by angle_deg about the camera y axis."""
    a = np.radians(angle_deg)
    n = np.array([np.sin(a), 0.0, -np.cos(a)])
    u = np.arange(intr.width)[None, :]
    v = np.arange(intr.height)[:, None]
    rx, ry = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
    denom = n[0] * rx + n[1] * ry + n[2] * 1.0
    return ((n[2] * z0) / denom * np.ones_like(ry)).astype(np.float32)


def box_scene(intr=INTR, z_bg=0.7, z_fg=0.5, box=(140, 220, 260, 380)):
    d = flat(z_bg, intr)
    r0, r1, c0, c1 = box
    d[r0:r1, c0:c1] = z_fg
    return d


# ----------------------------------------------------------------------------- d435


def test_d435_formula_values():
    # z^2 s / (f B) with the stereo imager's f = 424 px, B = 50 mm, s = 0.08 px
    assert d435_axial_sigma_m(0.5) == pytest.approx(0.000943, abs=2e-6)
    assert d435_axial_sigma_m(1.0) == pytest.approx(0.003774, abs=2e-6)
    assert noise_parameters("d435")["stereo_focal_px"] == 424.0


@pytest.mark.parametrize("z", [0.5, 1.0])
def test_d435_axial_std_on_flat_plane(z):
    rng = np.random.default_rng(1)
    out = apply_noise("d435", flat(z), INTR, rng, **D435_CLEAN)
    assert np.all(out > 0)
    err = out.astype(np.float64) - z
    assert abs(err.mean()) < 0.05 * d435_axial_sigma_m(z)
    assert err.std() == pytest.approx(d435_axial_sigma_m(z), rel=0.15)
    # with the default 1 mm quantisation the std is sqrt(sigma^2 + q^2/12)
    q = apply_noise("d435", flat(z), INTR, np.random.default_rng(2),
                    **{**D435_CLEAN, "quantisation_m": 0.001}).astype(np.float64) - z
    assert q.std() == pytest.approx(np.sqrt(d435_axial_sigma_m(z) ** 2 + 1e-6 / 12), rel=0.15)


def test_d435_quantised_to_1mm():
    out = apply_noise("d435", tilted_plane(INTR, 0.6, 30), INTR, np.random.default_rng(3))
    valid = out[out > 0].astype(np.float64)
    assert valid.size > 0.9 * out.size
    np.testing.assert_allclose(valid * 1000, np.round(valid * 1000), atol=1e-3)
    assert len(np.unique(np.round(valid * 1000))) > 10


def test_d435_holes_at_depth_edges():
    depth = box_scene()
    out = apply_noise("d435", depth, INTR, np.random.default_rng(4), shadow=False, dropout_prob=0.0,
                      lateral_sigma_px=0.0)
    holes = out == 0
    edges = depth_edges(depth)
    assert edges.sum() > 400
    assert holes[edges].mean() > 0.5  # ~edge_hole_prob
    far_from_edges = np.ones_like(edges)
    far_from_edges[130:230, 250:390] = False
    assert holes[far_from_edges].mean() < 0.001


def test_d435_shadow_band_left_of_foreground():
    z_bg, z_fg = 0.7, 0.5
    depth = box_scene(z_bg=z_bg, z_fg=z_fg)
    width = INTR.fx * 0.05 * (1 / z_fg - 1 / z_bg)  # ~13.2 px
    shadow = stereo_shadow_mask(depth, INTR.fx, 0.05, "left")
    row = shadow[180]
    cols = np.nonzero(row)[0]
    assert cols.max() == 259 and abs(len(cols) - width) <= 1.0  # band ends at the box's left edge
    assert not shadow[180, 380:].any() and not shadow[100].any()  # nothing right of / above the box
    out = apply_noise("d435", depth, INTR, np.random.default_rng(5), edge_hole_prob=0.0, dropout_prob=0.0,
                      lateral_sigma_px=0.0)
    assert np.all(out[150:210, 262 - int(width):258] == 0)  # band is a hole
    assert np.all(out[150:210, 385:400] > 0)  # no band on the right
    mirrored = stereo_shadow_mask(depth, INTR.fx, 0.05, "right")
    assert mirrored[180, 380:].any() and not mirrored[180, :260].any()


def test_d435_grazing_holes():
    rng = np.random.default_rng(6)
    kw = dict(edge_hole_prob=0.0, shadow=False, dropout_prob=0.0)
    steep = apply_noise("d435", tilted_plane(SMALL, 0.6, 84), SMALL, rng, **kw)
    mild = apply_noise("d435", tilted_plane(SMALL, 0.6, 40), SMALL, rng, **kw)
    assert (steep == 0).mean() > 0.5
    assert (mild == 0).mean() < 0.01
    theta = incidence_angle(tilted_plane(SMALL, 0.6, 40), SMALL, "view_ray")
    ang = np.degrees(np.nanmedian(theta))
    assert 30 < ang < 50


def test_d435_lateral_jitter_moves_edges_by_about_half_a_pixel():
    depth = flat(0.7)
    depth[:, 320:] = 0.5  # vertical step edge
    kw = dict(D435_CLEAN, subpixel_px=0.0)
    out = apply_noise("d435", depth, INTR, np.random.default_rng(7), **kw)
    left_neighbour = out[:, 319]  # takes the foreground value when du rounds to >= +1 (P ~ 0.16)
    frac = np.mean(np.isclose(left_neighbour, 0.5))
    assert 0.08 < frac < 0.25
    assert np.all(np.isclose(out[:, :310], 0.7)) and np.all(np.isclose(out[:, 330:], 0.5))
    none = apply_noise("d435", depth, INTR, np.random.default_rng(7), **{**kw, "lateral_sigma_px": 0.0})
    np.testing.assert_array_equal(none, depth)


# ----------------------------------------------------------------------------- kinect


@pytest.mark.parametrize("z", [0.5, 1.0])
def test_kinect_std_at_normal_incidence(z):
    out = apply_noise("kinect", flat(z), INTR, np.random.default_rng(8))
    err = out.astype(np.float64) - z
    expected = kinect_axial_sigma_m(z, 0.0)  # 1.219 mm at 0.5 m, 1.884 mm at 1.0 m
    assert err.std() == pytest.approx(expected, rel=0.05)


def test_kinect_formulas_and_angle_term():
    assert kinect_axial_sigma_m(0.5) == pytest.approx(0.0012 + 0.0019 * 0.01)
    t = np.radians(60)
    assert kinect_axial_sigma_m(1.0, t) == pytest.approx(0.0012 + 0.0019 * 0.36 + 0.0001 * t**2 / (np.pi / 2 - t) ** 2)
    assert kinect_lateral_sigma_px(t) == pytest.approx(0.8 + 0.035 * t / (np.pi / 2 - t))
    # on a plane tilted by 45 deg (theta against the optical axis) the std follows the angle term
    t = np.radians(45)
    depth = tilted_plane(SMALL, 0.8, 45)
    assert np.all(depth > 0)
    out = apply_noise("kinect", depth, SMALL, np.random.default_rng(9), lateral=False)
    err = (out - depth)[10:-10, 10:-10].astype(np.float64)
    sigma = kinect_axial_sigma_m(depth[10:-10, 10:-10], t)
    assert np.std(err / sigma) == pytest.approx(1.0, rel=0.1)


# ----------------------------------------------------------------------------- dexnet


def test_dexnet_global_scale_std():
    small = CameraIntrinsics(width=32, height=32, fx=30.0, fy=30.0, cx=15.5, cy=15.5)
    z = 0.6
    scales = []
    for seed in range(300):
        out = apply_noise("dexnet", flat(z, small), small, np.random.default_rng(seed))
        scales.append(np.median(out) / z)
    scales = np.array(scales)
    assert scales.mean() == pytest.approx(1.0, abs=0.01)
    assert scales.std() == pytest.approx(1 / np.sqrt(1000), rel=0.15)


def test_dexnet_smooth_field():
    z = 0.6
    out = apply_noise("dexnet", flat(z), INTR, np.random.default_rng(10), gamma_shape=0.0)  # no scale
    e = out.astype(np.float64) - z
    assert 0.5 * 0.005 < e.std() < 1.0 * 0.005
    # smooth: neighbouring pixels nearly equal, the field varies on the 4-px grid scale
    corr = np.corrcoef(e[:, :-1].ravel(), e[:, 1:].ravel())[0, 1]
    assert corr > 0.9


# ----------------------------------------------------------------------------- all models


@pytest.mark.parametrize("name", sorted(NOISE_MODELS))
def test_determinism_and_holes_preserved(name):
    depth = box_scene(SMALL, box=(40, 80, 50, 110))
    depth[5:10, 5:20] = 0.0  # a hole in the input
    depth[12, 12] = np.nan
    before = depth.copy()
    a = apply_noise(name, depth, SMALL, np.random.default_rng(11))
    b = apply_noise(name, depth, SMALL, np.random.default_rng(11))
    np.testing.assert_array_equal(np.nan_to_num(depth), np.nan_to_num(before))  # input untouched
    assert a.dtype == np.float32 and a.shape == depth.shape
    np.testing.assert_array_equal(a, b)
    assert np.all(a[5:10, 5:20] == 0) and a[12, 12] == 0 and np.all(np.isfinite(a)) and np.all(a >= 0)
    if name != "none":
        c = apply_noise(name, depth, SMALL, np.random.default_rng(12))
        assert not np.array_equal(a, c)


def test_none_is_identity():
    depth = tilted_plane(SMALL, 0.6, 30)
    out = apply_noise("none", depth, SMALL, None)
    np.testing.assert_array_equal(out, depth)
    assert out is not depth


def test_registry_and_validation():
    assert set(NOISE_MODELS) == {"d435", "kinect", "dexnet", "none"}
    with pytest.raises(ValueError):
        apply_noise("sonar", flat(0.5, SMALL), SMALL, np.random.default_rng(0))
    with pytest.raises(ValueError):
        apply_noise("d435", flat(0.5, SMALL), SMALL, np.random.default_rng(0), no_such=1)
    with pytest.raises(TypeError):
        apply_noise("d435", flat(0.5, SMALL), SMALL, None)
    for name in NOISE_MODELS:
        assert NOISE_MODELS[name].__doc__

"""sbgrasp.sim.filters must be bit-identical to the scipy.ndimage calls it replaced in the noise model."""

import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

from sbgrasp.sim.filters import binary_dilation_cross, gaussian_filter_reflect

SHAPES = [(360, 640), (37, 53), (121, 17), (1, 9), (9, 1), (2, 3), (64, 65)]
SIGMAS = [0.1, 0.3, 0.5, 0.7, 1.0, 1.3, 2.0, 2.5, 3.3, 5.0, 7.7, 10.0, 13.0, 20.0]


def _ulps(a: np.ndarray, b: np.ndarray) -> int:
    ia = a.view(np.int32).astype(np.int64)
    ib = b.view(np.int32).astype(np.int64)
    return int(np.abs(ia - ib).max())


@pytest.mark.parametrize("shape", SHAPES)
def test_gaussian_filter_bit_identical_to_scipy(shape):
    rng = np.random.default_rng(1000 * shape[0] + shape[1])
    for sigma in SIGMAS:
        for truncate in (3.0, 4.0):
            f = rng.standard_normal(shape, dtype=np.float32)
            want = ndimage.gaussian_filter(f, sigma, mode="reflect", truncate=truncate)
            got = gaussian_filter_reflect(f, sigma, truncate=truncate)
            assert got.dtype == want.dtype == np.float32
            assert np.array_equal(got, want), (shape, sigma, truncate, _ulps(got, want))


def test_gaussian_filter_radius_near_and_beyond_image_size():
    rng = np.random.default_rng(7)
    for shape, sigma in [((20, 30), 6.0), ((20, 30), 9.9), ((5, 7), 3.0), ((4, 4), 20.0)]:
        f = rng.standard_normal(shape, dtype=np.float32)
        want = ndimage.gaussian_filter(f, sigma, mode="reflect", truncate=3.0)
        assert np.array_equal(gaussian_filter_reflect(f, sigma, truncate=3.0), want), (shape, sigma)


def test_gaussian_filter_float64_and_input_untouched():
    f = np.random.default_rng(3).standard_normal((33, 47))
    before = f.copy()
    got = gaussian_filter_reflect(f, 1.7, truncate=3.0)
    assert got.dtype == np.float64
    assert np.array_equal(got, ndimage.gaussian_filter(f, 1.7, mode="reflect", truncate=3.0))
    assert np.array_equal(f, before)


def test_binary_dilation_matches_scipy():
    rng = np.random.default_rng(11)
    for shape in SHAPES:
        for p in (0.001, 0.02, 0.3):
            mask = rng.random(shape) < p
            for iterations in (1, 2, 3, 4):
                want = ndimage.binary_dilation(mask, iterations=iterations)
                got = binary_dilation_cross(mask, iterations=iterations)
                assert got.dtype == bool
                assert np.array_equal(got, want), (shape, p, iterations)
    mask = rng.random((40, 50)) < 0.001  # iterations < 1: until nothing changes, as scipy
    assert np.array_equal(binary_dilation_cross(mask, 0), ndimage.binary_dilation(mask, iterations=0))


def test_d435_noise_unchanged_against_scipy(monkeypatch):
    from sbgrasp.core.camera import d435_640x360
    from sbgrasp.sim import noise

    intr = d435_640x360()
    depth = np.full((intr.height, intr.width), 0.8, dtype=np.float32)
    depth[100:250, 200:420] = 0.6  # a box on a table: edges, shadow
    depth[:5, :] = 0.0
    params = dict(edge_hole_prob=0.5, edge_hole_width_px=4, lateral_smooth_px=2.5)
    got = noise.d435_noise(depth, intr, np.random.default_rng(5), **params)
    monkeypatch.setattr(noise, "gaussian_filter_reflect",
                        lambda f, s, truncate: ndimage.gaussian_filter(f, s, mode="reflect", truncate=truncate))
    monkeypatch.setattr(noise, "binary_dilation_cross", lambda m, iterations: ndimage.binary_dilation(m, iterations=iterations))
    want = noise.d435_noise(depth, intr, np.random.default_rng(5), **params)
    assert np.array_equal(got, want)


def test_noise_import_does_not_load_scipy():
    code = "import sys, sbgrasp.sim.noise; print('scipy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"

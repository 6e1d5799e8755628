"""Small numpy-only image filters, bit-identical to the ``scipy.ndimage`` calls they replace.

:mod:`sbgrasp.sim.noise` runs in every trial worker; importing ``scipy.ndimage``
there costs ~0.4 s per process, for two functions. These re-implement exactly
the arithmetic scipy 1.17 uses (``gaussian_filter`` -> ``correlate1d`` ->
``NI_Correlate1D`` in ``ni_filters.c``), so results are bit-identical and trial
outcomes do not change; ``tests/test_filters.py`` checks this against scipy.
All sizes are in pixels.
"""

from __future__ import annotations

import numpy as np


def gaussian_kernel_1d(sigma: float, radius: int) -> np.ndarray:
    """Normalised float64 Gaussian weights at offsets ``-radius..radius`` px (scipy's ``_gaussian_kernel1d``, order 0)."""
    x = np.arange(-radius, radius + 1)
    phi = np.exp(-0.5 / (sigma * sigma) * x**2)
    return phi / phi.sum()


def _correlate_symmetric(image: np.ndarray, weights: np.ndarray, axis: int) -> np.ndarray:
    """Correlate ``image`` along ``axis`` with a symmetric odd-length kernel, mode "reflect".

    Same arithmetic as scipy's ``NI_Correlate1D`` symmetric branch: per output
    pixel, in double precision, ``w[0] * x[i]`` then ``+= (x[i-j] + x[i+j]) * w[j]``
    for ``j = r, r-1, ..., 1``; the result is cast back to ``image.dtype``.
    scipy's "reflect" (edge pixel repeated) is numpy's pad mode "symmetric"
    (``d c b a | a b c d | d c b a``).
    """
    r = (len(weights) - 1) // 2
    n = image.shape[axis]
    if r < n:
        pad = [(0, 0)] * image.ndim
        pad[axis] = (r, r)
        x = np.pad(image.astype(np.float64), pad, mode="symmetric")
    else:  # the extension wraps more than once: period 2n
        k = np.arange(-r, n + r) % (2 * n)
        k = np.where(k >= n, 2 * n - 1 - k, k)
        x = np.take(image, k, axis=axis).astype(np.float64)

    def window(start: int) -> tuple:
        index = [slice(None)] * image.ndim
        index[axis] = slice(start, start + n)
        return tuple(index)

    acc = x[window(r)] * weights[r]
    tmp = np.empty_like(acc)
    for j in range(r, 0, -1):
        # acc += (x[i-j] + x[i+j]) * fw[-j], fw[-j] = weights[r - j] (scipy passes the kernel reversed)
        np.add(x[window(r - j)], x[window(r + j)], out=tmp)
        tmp *= weights[r - j]
        acc += tmp
    return acc.astype(image.dtype)


def gaussian_filter_reflect(image: np.ndarray, sigma: float, truncate: float = 4.0) -> np.ndarray:
    """Gaussian blur of a floating-point image, std ``sigma`` px, border mode "reflect".

    The kernel radius is ``int(truncate * sigma + 0.5)`` px; axes are filtered in
    order 0, 1, ..., each pass rounded to the input dtype. Bit-identical to
    ``scipy.ndimage.gaussian_filter(image, sigma, mode="reflect", truncate=truncate)``
    for float32/float64 input. Returns a new array of the input's dtype.
    """
    image = np.asarray(image)
    if not np.issubdtype(image.dtype, np.floating):
        raise TypeError(f"gaussian_filter_reflect needs a floating-point image, got {image.dtype}")
    sigma = float(sigma)
    if sigma <= 1e-15:  # scipy skips such axes: a plain copy
        return image.copy()
    radius = int(truncate * sigma + 0.5)
    if radius < 0:
        raise ValueError("radius must be a non-negative integer")
    weights = gaussian_kernel_1d(sigma, radius)[::-1]  # as scipy (correlate, not convolve)
    out = image
    for axis in range(image.ndim):
        out = _correlate_symmetric(out, weights, axis)
    return out


def binary_dilation_cross(mask: np.ndarray, iterations: int = 1) -> np.ndarray:
    """Dilate a 2-D boolean mask ``iterations`` times with the 3x3 cross (4-connectivity).

    Each iteration ORs every pixel with its 4 neighbours; outside the image
    counts as False. ``iterations < 1`` repeats until nothing changes. Equals
    ``scipy.ndimage.binary_dilation(mask, iterations=iterations)`` (default
    structure, border 0). Returns a new bool array.
    """
    m = np.asarray(mask).astype(bool)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {m.shape}")
    i = 0
    while iterations < 1 or i < iterations:
        d = m.copy()
        d[1:, :] |= m[:-1, :]
        d[:-1, :] |= m[1:, :]
        d[:, 1:] |= m[:, :-1]
        d[:, :-1] |= m[:, 1:]
        i += 1
        if iterations < 1 and np.array_equal(d, m):
            break
        m = d
    return m

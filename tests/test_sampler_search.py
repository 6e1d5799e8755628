"""The sampler's radius search: the Open3D and SciPy KD-trees give the same index sets in the same
(ascending) order, so a detector's grasps do not depend on which of the two is loaded."""

from __future__ import annotations

import numpy as np
import pytest

from sbgrasp.detectors import sampler


def _search(points: np.ndarray, use_open3d: bool, monkeypatch) -> "sampler._RadiusSearch":
    import open3d as o3d

    monkeypatch.setitem(__import__("sys").modules, "open3d", o3d if use_open3d else None)
    return sampler._RadiusSearch(points)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_open3d_and_scipy_neighbourhoods_are_identical(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    # a quantised cloud (depth voxels, as the detectors see it) and points exactly on the sphere
    points = np.round(rng.random((4000, 3)) * [0.2, 0.2, 0.1] / 0.003) * 0.003
    a, b = _search(points, True, monkeypatch), _search(points, False, monkeypatch)
    assert a._scipy is None and b._scipy is not None
    for q in points[rng.choice(len(points), 300, replace=False)]:
        ia, ib = a(q, 0.03), b(q, 0.03)
        assert ia.dtype == ib.dtype == np.int64
        assert np.array_equal(ia, ib)
        assert np.all(np.diff(ia) > 0)
        inside = np.flatnonzero(np.linalg.norm(points - q, axis=1) < 0.03 - 1e-9)
        assert set(inside) <= set(ia.tolist())


def test_sampled_grasps_do_not_depend_on_the_search(monkeypatch):
    rng = np.random.default_rng(5)
    points = rng.random((1200, 3)) * [0.06, 0.03, 0.04]
    normals = rng.normal(size=points.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    import open3d as o3d

    out = []
    for loaded in (o3d, None):
        monkeypatch.setitem(__import__("sys").modules, "open3d", loaded)
        out.append(sampler.sample_grasps(points, normals, -0.001, np.random.default_rng(3),
                                          sampler.SamplerConfig(num_seeds=60)))
    assert len(out[0]) > 0
    assert np.array_equal(out[0], out[1])

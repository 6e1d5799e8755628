"""Point operators against brute-force numpy references on small random clouds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sbgrasp.grasp import rotation_from_approach
from sbgrasp.nn import pointops as po


def _cloud(B=2, N=300, seed=0, scale=0.1, offset=(0.0, 0.0, 0.6)):
    rng = np.random.default_rng(seed)
    return (rng.random((B, N, 3)) * scale + np.asarray(offset)).astype(np.float32)


# ---------------------------------------------------------------- references


def ref_fps(p: np.ndarray, m: int) -> np.ndarray:
    p = p.astype(np.float64)
    out = [0]
    dist = np.full(len(p), np.inf)
    for _ in range(m - 1):
        dist = np.minimum(dist, ((p - p[out[-1]]) ** 2).sum(1))
        out.append(int(np.argmax(dist)))
    return np.asarray(out)


def ref_first_hits(inside: np.ndarray, k: int, empty_value: int) -> np.ndarray:
    hits = np.nonzero(inside)[0][:k]
    if len(hits) == 0:
        return np.full(k, empty_value)
    return np.concatenate([hits, np.full(k - len(hits), hits[0])])


def ref_ball(p, c, r, k):
    return np.stack([ref_first_hits(((p - ci) ** 2).sum(1) < r * r, k, 0) for ci in c])


def ref_cylinder(p, c, R, r, hmin, hmax, k):
    out = []
    for ci, Ri in zip(c, R):
        q = (p - ci) @ Ri  # rows: R^T (p - c)
        inside = (q[:, 1] ** 2 + q[:, 2] ** 2 < r * r) & (q[:, 0] > hmin) & (q[:, 0] < hmax)
        out.append(ref_first_hits(inside, k, int(np.argmin(((p - ci) ** 2).sum(1)))))
    return np.stack(out)


def ref_knn(q, p, k):
    d = np.sqrt(((q[:, None] - p[None]) ** 2).sum(-1))
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    if idx.shape[1] < k:
        idx = np.concatenate([idx, np.repeat(idx[:, :1], k - idx.shape[1], axis=1)], axis=1)
    return np.take_along_axis(d, idx, 1), idx


# ---------------------------------------------------------------- tests


@pytest.fixture(params=["numpy", "torch"])
def select_path(request, monkeypatch):
    """Run a test through the CPU (numpy) and the CUDA-style (torch) selection code."""
    monkeypatch.setattr(po, "_FORCE_TORCH_SELECT", request.param == "torch")
    return request.param


@pytest.mark.parametrize("npoint", [1, 17, 64])
def test_fps_matches_reference_both_paths(npoint):
    x = _cloud(2, 200, seed=1)
    got = po.furthest_point_sample(torch.from_numpy(x), npoint).numpy()
    got_t = po._fps_torch(torch.from_numpy(x), npoint).numpy()
    for b in range(2):
        ref = ref_fps(x[b], npoint)
        np.testing.assert_array_equal(got[b], ref)
        np.testing.assert_array_equal(got_t[b], ref)
    assert len(np.unique(got[0])) == npoint


def test_fps_more_points_than_cloud_repeats_index_zero():
    x = torch.from_numpy(_cloud(1, 5, seed=2))
    idx = po.furthest_point_sample(x, 8)[0].tolist()
    assert sorted(idx[:5]) == [0, 1, 2, 3, 4]
    assert idx[5:] == [0, 0, 0]


def test_ball_query_matches_reference_and_pads_with_first_hit(select_path):
    x = _cloud(2, 400, seed=3)
    c = x[:, ::37].copy()
    c[:, -1] += 5.0  # a far centre: no hit -> zeros
    got = po.ball_query(torch.from_numpy(x), torch.from_numpy(c), 0.02, 8).numpy()
    for b in range(2):
        np.testing.assert_array_equal(got[b], ref_ball(x[b].astype(np.float64), c[b].astype(np.float64), 0.02, 8))
    assert (got[:, -1] == 0).all()
    # sparse neighbourhoods do occur here, so the padding path is exercised
    counts = [len(np.unique(row)) for row in got[0, :-1]]
    assert min(counts) < 8


def test_first_k_true_against_python(select_path):
    rng = np.random.default_rng(4)
    m = rng.random((3, 5, 40)) < 0.15
    idx, cnt = po.first_k_true(torch.from_numpy(m), 4)
    for i in range(3):
        for j in range(5):
            hits = np.nonzero(m[i, j])[0]
            assert cnt[i, j] == min(4, len(hits))
            np.testing.assert_array_equal(idx[i, j].numpy(), ref_first_hits(m[i, j], 4, 0))


def test_knn_matches_reference_and_pads_when_few_points():
    x = _cloud(2, 150, seed=5)
    q = _cloud(2, 20, seed=6)
    d, i = po.knn(torch.from_numpy(q), torch.from_numpy(x), 7)
    for b in range(2):
        rd, ri = ref_knn(q[b].astype(np.float64), x[b].astype(np.float64), 7)
        np.testing.assert_array_equal(i[b].numpy(), ri)
        np.testing.assert_allclose(d[b].numpy(), rd, atol=1e-6)
    # fewer reference points than k
    d2, i2 = po.knn(torch.from_numpy(q), torch.from_numpy(x[:, :3]), 5)
    assert i2.shape == (2, 20, 5)
    for b in range(2):
        _, ri = ref_knn(q[b].astype(np.float64), x[b, :3].astype(np.float64), 5)
        np.testing.assert_array_equal(i2[b].numpy(), ri)
        assert (i2[b, :, 3:] == i2[b, :, :1]).all()


def test_knn_precision_far_from_origin():
    # mm-scale neighbourhoods a metre away must not be blurred by float32 cancellation
    rng = np.random.default_rng(7)
    x = (rng.random((1, 100, 3)) * 0.005 + [0.3, -0.2, 1.2]).astype(np.float32)
    d, i = po.knn(torch.from_numpy(x), torch.from_numpy(x), 1)
    assert (i[0, :, 0].numpy() == np.arange(100)).all()
    assert float(d.max()) < 1e-5  # micrometres


def _rotations(n, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, 3))
    return rotation_from_approach(a, rng.random(n) * np.pi).astype(np.float32)


def test_cylinder_query_matches_reference(select_path):
    x = _cloud(2, 500, seed=8, scale=0.12)
    c = x[:, ::50].copy()
    c[:, 0] += [5.0, 0, 0]  # an empty cylinder -> the nearest point
    R = np.stack([_rotations(c.shape[1], 9), _rotations(c.shape[1], 10)])
    got = po.cylinder_query(torch.from_numpy(x), torch.from_numpy(c), torch.from_numpy(R), 0.03, -0.02, 0.03, 10)
    for b in range(2):
        ref = ref_cylinder(x[b].astype(np.float64), c[b].astype(np.float64), R[b].astype(np.float64),
                           0.03, -0.02, 0.03, 10)
        np.testing.assert_array_equal(got[b].numpy(), ref)


def test_multi_cylinder_query_matches_single_and_local_coordinates(select_path):
    x = _cloud(1, 600, seed=11, scale=0.15)
    c = x[:, ::60].copy()
    R = _rotations(c.shape[1], 12)[None]
    radii, hmaxs = (0.02, 0.05), (0.01, 0.04)
    tx, tc, tR = map(torch.from_numpy, (x, c, R))
    idx, loc = po.multi_cylinder_query(tx, tc, tR, radii, -0.02, hmaxs, 12, return_local=True)
    assert idx.shape == (1, c.shape[1], 2, 2, 12) and loc.shape == (1, c.shape[1], 2, 2, 12, 3)
    for ri, r in enumerate(radii):
        for hi, h in enumerate(hmaxs):
            ref = ref_cylinder(x[0].astype(np.float64), c[0].astype(np.float64), R[0].astype(np.float64),
                               r, -0.02, h, 12)
            np.testing.assert_array_equal(idx[0, :, ri, hi].numpy(), ref)
    # local = R^T (p - c) of the gathered points
    p = x[0][idx[0].numpy()]  # (S, 2, 2, 12, 3)
    want = np.einsum("sji,sabkj->sabki", R[0], p - c[0][:, None, None, None])
    np.testing.assert_allclose(loc[0].numpy(), want, atol=2e-6)
    inside = (loc[..., 1] ** 2 + loc[..., 2] ** 2 < 0.05 ** 2 + 1e-9)
    assert bool(inside[0, :, 1].all())


def test_cylinder_query_chunking_is_invisible(monkeypatch):
    x = _cloud(1, 300, seed=13)
    c = x[:, ::10].copy()
    R = _rotations(c.shape[1], 14)[None]
    args = (torch.from_numpy(x), torch.from_numpy(c), torch.from_numpy(R), (0.02, 0.04), -0.02, (0.02, 0.04), 6)
    full = po.multi_cylinder_query(*args)
    monkeypatch.setattr(po, "CHUNK_ELEMS", 700)  # a few rows per chunk
    np.testing.assert_array_equal(po.multi_cylinder_query(*args).numpy(), full.numpy())
    b_full = po.ball_query(args[0], args[1], 0.03, 5)
    monkeypatch.setattr(po, "CHUNK_ELEMS", 1 << 22)
    np.testing.assert_array_equal(po.ball_query(args[0], args[1], 0.03, 5).numpy(), b_full.numpy())


def test_three_interpolation_matches_reference_and_grads():
    known = _cloud(2, 30, seed=15)
    unknown = _cloud(2, 50, seed=16)
    feats = torch.randn(2, 4, 30, dtype=torch.float32, requires_grad=True)
    out = po.interpolate_features(torch.from_numpy(unknown), torch.from_numpy(known), feats)
    assert out.shape == (2, 4, 50)
    f = feats.detach().numpy()
    for b in range(2):
        d, i = ref_knn(unknown[b].astype(np.float64), known[b].astype(np.float64), 3)
        w = 1.0 / (d + 1e-8)
        w /= w.sum(1, keepdims=True)
        want = np.einsum("cnk,nk->cn", f[b][:, i], w)
        np.testing.assert_allclose(out[b].detach().numpy(), want, rtol=1e-4, atol=1e-5)
    out.sum().backward()
    assert torch.isfinite(feats.grad).all()
    # interpolating at a known point returns its feature
    o2 = po.interpolate_features(torch.from_numpy(known[:, :5]), torch.from_numpy(known), feats.detach())
    np.testing.assert_allclose(o2.numpy(), f[:, :, :5], atol=1e-4)


def test_interpolation_with_fewer_than_three_known_points():
    known = torch.from_numpy(_cloud(1, 2, seed=17))
    feats = torch.tensor([[[1.0, 3.0]]])
    out = po.interpolate_features(torch.from_numpy(_cloud(1, 4, seed=18)), known, feats)
    assert out.shape == (1, 1, 4) and torch.isfinite(out).all()
    assert float(out.min()) >= 1.0 - 1e-6 and float(out.max()) <= 3.0 + 1e-6


def test_gathers():
    x = torch.arange(24.0).view(1, 8, 3)
    idx = torch.tensor([[[0, 7], [3, 3]]])
    assert gp_equal(po.gather_points(x, idx), x[0][idx[0]][None])
    f = x.transpose(1, 2).contiguous()
    g = po.gather_features(f, idx)
    assert g.shape == (1, 3, 2, 2)
    assert gp_equal(g.permute(0, 2, 3, 1), x[0][idx[0]][None])


def gp_equal(a, b):
    return bool(torch.equal(a, b))

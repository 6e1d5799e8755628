"""The paired unit-swap permutation test (clutter SR / SCR over scenes, AP over piles)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sbgrasp.trials.stats import cluster_means, paired_permutation_test


def _brute_force_p(na, da, nb, db):
    """Two-sided mid-p by enumeration: twice the smaller tail, ties at half weight."""
    obs = sum(nb) / sum(db) - sum(na) / sum(da)
    above = below = tied = total = 0
    for swap in itertools.product((False, True), repeat=len(na)):
        a = [(b_, bd) if s else (a_, ad) for s, a_, ad, b_, bd in zip(swap, na, da, nb, db)]
        b = [(a_, ad) if s else (b_, bd) for s, a_, ad, b_, bd in zip(swap, na, da, nb, db)]
        t = sum(x for x, _ in b) / sum(y for _, y in b) - sum(x for x, _ in a) / sum(y for _, y in a)
        tied += abs(t - obs) <= 1e-12
        above += t > obs + 1e-12
        below += t < obs - 1e-12
        total += 1
    return min(1.0, 2 * min(above + tied / 2, below + tied / 2) / total)


def test_exact_p_matches_brute_force():
    na, da = [2, 3, 1, 4, 0, 5, 2], [8, 8, 5, 7, 3, 8, 6]
    nb, db = [4, 5, 3, 4, 2, 6, 5], [6, 7, 5, 6, 4, 7, 6]
    r = paired_permutation_test(na, da, nb, db)
    assert r.method == "exact" and r.n_patterns == 2 ** 7
    assert r.p == pytest.approx(_brute_force_p(na, da, nb, db))
    assert r.diff == pytest.approx(sum(nb) / sum(db) - sum(na) / sum(da))


def test_monte_carlo_agrees_with_exact():
    rng = np.random.default_rng(3)
    da = rng.integers(4, 9, 14)
    db = rng.integers(4, 9, 14)
    na, nb = rng.binomial(da, 0.4), rng.binomial(db, 0.6)
    exact = paired_permutation_test(na, da, nb, db)
    mc = paired_permutation_test(na, da, nb, db, exact_max_units=0, n_resamples=40000, seed=1)
    assert mc.method == "monte carlo" and exact.method == "exact"
    assert abs(mc.p - exact.p) < 4 * mc.p_mc_se + 1e-3
    assert mc.p_mc_se > 0


@pytest.mark.parametrize("seed", range(6))
def test_interval_excludes_zero_exactly_when_p_is_small(seed):
    rng = np.random.default_rng(seed)
    n = 12 + seed * 5
    da, db = rng.integers(3, 9, n), rng.integers(3, 9, n)
    shift = 0.03 * seed
    na, nb = rng.binomial(da, 0.45), rng.binomial(db, min(0.95, 0.45 + shift))
    r = paired_permutation_test(na, da, nb, db, n_resamples=5000)
    lo, hi = r.ci
    assert lo <= r.diff <= hi
    excludes = lo > 0 or hi < 0
    if abs(r.p - 0.05) > 0.005:  # right at alpha the bisection's 1e-4 may fall either way
        assert excludes == (r.p < 0.05), (r.p, r.ci)


def test_no_difference_gives_p_one_and_identical_runs():
    na, da = [1, 2, 3, 0], [4, 4, 5, 3]
    r = paired_permutation_test(na, da, na, da)
    assert r.diff == 0 and r.p == 1.0 and r.ci[0] <= 0 <= r.ci[1]


def test_one_sided_alternatives():
    na, da = [1, 1, 2, 1, 0, 1, 2, 1], [6] * 8
    nb, db = [4, 5, 5, 4, 3, 4, 5, 4], [6] * 8
    better = paired_permutation_test(na, da, nb, db, alternative="greater")
    worse = paired_permutation_test(na, da, nb, db, alternative="less")
    assert better.p == pytest.approx(0.5 / 256) and worse.p == pytest.approx(1 - 0.5 / 256)  # mid-p


def test_empty_units_are_left_out():
    r = paired_permutation_test([1, 0, 2], [3, 0, 4], [2, 1, 3], [3, 2, 4])
    assert r.n_units == 2


def test_null_rejection_rate_is_near_alpha():
    """Two runs of one process: about 5 % of comparisons reject at 0.05 (the benchmark checks
    0.04-0.06 over 2,000; this loop of 400 only guards against a gross error)."""
    rng = np.random.default_rng(11)
    rejected = 0
    sims = 400
    for _ in range(sims):
        p_scene = rng.uniform(0.2, 0.8, 30)
        da, db = rng.integers(4, 9, 30), rng.integers(4, 9, 30)
        na, nb = rng.binomial(da, p_scene), rng.binomial(db, p_scene)
        rejected += paired_permutation_test(na, da, nb, db, n_resamples=1000, interval=False).p < 0.05
    assert 0.02 <= rejected / sims <= 0.09


def test_cluster_means():
    ids, means = cluster_means([1.0, 3.0, 5.0, 2.0], ["a", "a", "b", "c"])
    assert ids == ["a", "b", "c"] and means.tolist() == [2.0, 5.0, 2.0]
    with pytest.raises(ValueError):
        cluster_means([1.0], ["a", "b"])


def test_interval_and_p_agree_at_ties():
    """Units with equal outcomes in both runs make p jump at a shift of exactly 0; the interval
    still holds 0 exactly when p >= 0.05 (a clutter SCR case of that kind, and random ones)."""
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(300):
        n = int(rng.integers(17, 45))
        placed = rng.integers(5, 7, n)
        q = rng.uniform(0.3, 1.0, n)
        ra, rb = rng.binomial(placed, q), rng.binomial(placed, np.clip(q + 0.08, 0, 1))
        r = paired_permutation_test(ra, placed, rb, placed, n_resamples=2000, seed=int(rng.integers(1 << 30)))
        if 0.02 < r.p < 0.09:
            checked += 1
            assert (r.ci[0] <= 0.0 <= r.ci[1]) == (r.p >= 0.05), (r.p, r.ci)
    assert checked >= 10

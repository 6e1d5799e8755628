"""Trial statistics against known values and scipy: Wilson, exact McNemar, paired bootstrap, proportion tests."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as st

from sbgrasp.trials.stats import (
    bootstrap_ratio_ci,
    mcnemar_exact,
    mcnemar_midp,
    mcnemar_power,
    paired_bootstrap,
    paired_bootstrap_ratio,
    two_proportion_test,
    wilson_interval,
)

# ----------------------------------------------------------------------------- Wilson


@pytest.mark.parametrize("k,n,lo,hi", [
    (8, 10, 0.4902, 0.9433),
    (5, 10, 0.2366, 0.7634),
    (0, 10, 0.0, 0.2775),
    (10, 10, 0.7225, 1.0),
    (13, 19, 0.4601, 0.8463),   # the paper's baseline clutter SR 68.42 % = 13/19
    (1, 1, 0.2065, 1.0),
])
def test_wilson_known_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


def test_wilson_edge_cases_and_confidence():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo95, hi95 = wilson_interval(30, 60)
    lo90, hi90 = wilson_interval(30, 60, confidence=0.90)
    assert lo95 < lo90 < 0.5 < hi90 < hi95
    # symmetric: k/n and (n-k)/n mirror each other
    lo, hi = wilson_interval(3, 17)
    lo2, hi2 = wilson_interval(14, 17)
    assert (lo, hi) == pytest.approx((1 - hi2, 1 - lo2), abs=1e-12)
    for bad in ((11, 10), (-1, 10), (1, -1)):
        with pytest.raises(ValueError):
            wilson_interval(*bad)
    with pytest.raises(ValueError):
        wilson_interval(1, 2, confidence=1.5)


def test_wilson_always_contains_the_estimate():
    for n in range(1, 40):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0


# ----------------------------------------------------------------------------- McNemar


@pytest.mark.parametrize("b,c", [(0, 1), (1, 6), (3, 14), (10, 10), (0, 7), (25, 12), (2, 0), (40, 60)])
def test_mcnemar_matches_binomtest(b, c):
    expected = st.binomtest(b, b + c, 0.5, alternative="two-sided").pvalue
    assert mcnemar_exact(b, c) == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert mcnemar_exact(b, c) == mcnemar_exact(c, b)


def test_mcnemar_no_discordant_pairs_and_known_value():
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(1, 6) == pytest.approx(0.125)  # 2 * (1 + 6) / 2**7
    assert mcnemar_exact(0, 5) == pytest.approx(0.0625)
    with pytest.raises(ValueError):
        mcnemar_exact(-1, 2)


# ----------------------------------------------------------------------------- paired bootstrap


def _paired_normal(seed=0, n=200, shift=0.3):
    rng = np.random.default_rng(seed)
    a = rng.normal(0.0, 1.0, n)
    b = a + shift + rng.normal(0.0, 0.5, n)
    return a, b


def test_paired_bootstrap_covers_true_difference():
    a, b = _paired_normal()
    diff, lo, hi, p = paired_bootstrap(a, b, n_boot=5000, seed=1)
    assert diff == pytest.approx(float(np.mean(b) - np.mean(a)))
    assert lo < 0.3 < hi
    assert lo > 0.0 and p < 0.001
    # the percentile interval is close to the normal-theory one for a mean difference
    se = np.std(b - a, ddof=1) / math.sqrt(a.size)
    assert hi - lo == pytest.approx(2 * 1.96 * se, rel=0.1)


def test_paired_bootstrap_is_deterministic_and_seeded():
    a, b = _paired_normal(seed=3, n=50)
    r1 = paired_bootstrap(a, b, seed=7)
    r2 = paired_bootstrap(list(a), list(b), seed=7)
    r3 = paired_bootstrap(a, b, seed=8)
    assert r1 == r2
    assert r1[0] == r3[0] and r1[1:3] != r3[1:3]


def test_paired_bootstrap_no_difference():
    x = np.array([1.0, 0.0, 1.0, 1.0, 0.0])
    diff, lo, hi, p = paired_bootstrap(x, x)
    assert (diff, lo, hi, p) == (0.0, 0.0, 0.0, 1.0)


def test_paired_bootstrap_non_vectorised_stat_and_errors():
    a, b = _paired_normal(seed=4, n=30)
    diff, lo, hi, _ = paired_bootstrap(a, b, stat=lambda x: float(np.median(x)), n_boot=300)
    assert diff == pytest.approx(np.median(b) - np.median(a))
    assert lo <= diff <= hi
    with pytest.raises(ValueError):
        paired_bootstrap([1, 2], [1])
    with pytest.raises(ValueError):
        paired_bootstrap([], [])


def test_paired_bootstrap_coverage_of_binary_outcomes():
    """Paired success indicators, true difference 0.2: the 95 % interval covers it most of the time."""
    rng = np.random.default_rng(11)
    covered = 0
    reps = 60
    for r in range(reps):
        u = rng.random(60)
        a = (u < 0.5).astype(float)
        b = (u < 0.7).astype(float)
        _, lo, hi, _ = paired_bootstrap(a, b, n_boot=1000, seed=r)
        covered += lo <= 0.2 <= hi
    assert covered / reps >= 0.85


def test_paired_bootstrap_ratio_hand_example():
    # scenes: successes / attempts per run
    sa, na = [4, 6, 2], [6, 7, 8]
    sb, nb = [5, 6, 5], [5, 6, 6]
    diff, lo, hi, p = paired_bootstrap_ratio(sa, na, sb, nb, n_boot=2000, seed=0)
    assert diff == pytest.approx(16 / 17 - 12 / 21)
    assert lo <= diff <= hi
    assert paired_bootstrap_ratio(sa, na, sb, nb, n_boot=2000, seed=0) == (diff, lo, hi, p)


def test_paired_bootstrap_ratio_equals_mean_bootstrap_with_unit_denominators():
    a, b = _paired_normal(seed=5, n=40)
    ones = np.ones(40)
    assert paired_bootstrap_ratio(a, ones, b, ones, seed=2) == pytest.approx(paired_bootstrap(a, b, seed=2))


def test_paired_bootstrap_ratio_handles_zero_denominators():
    # one scene has no attempts in run A (e.g. empty scene); resamples of only that scene are dropped
    diff, lo, hi, p = paired_bootstrap_ratio([0, 3], [0, 4], [1, 4], [1, 4], n_boot=500)
    assert diff == pytest.approx(5 / 5 - 3 / 4)
    assert all(math.isfinite(v) for v in (lo, hi, p))


def test_bootstrap_ratio_ci():
    rng = np.random.default_rng(0)
    den = rng.integers(5, 7, size=100)
    num = rng.binomial(den, 0.8)
    ratio, lo, hi = bootstrap_ratio_ci(num, den, n_boot=4000)
    assert ratio == pytest.approx(num.sum() / den.sum())
    assert lo < ratio < hi and lo < 0.8 < hi
    assert bootstrap_ratio_ci(num, den, n_boot=4000) == (ratio, lo, hi)


# ----------------------------------------------------------------------------- two-proportion test


def test_two_proportion_test_fisher_matches_scipy():
    p = two_proportion_test(18, 20, 10, 20)
    assert p == pytest.approx(st.fisher_exact([[10, 10], [18, 2]], alternative="less").pvalue)
    assert p < 0.01
    assert two_proportion_test(18, 20, 18, 20) > 0.5
    assert two_proportion_test(10, 20, 18, 20) > 0.99  # an improvement is no regression
    assert two_proportion_test(10, 20, 18, 20, alternative="greater") < 0.01
    assert two_proportion_test(0, 0, 3, 5) == 1.0


def test_two_proportion_test_z():
    k1, n1, k2, n2 = 80, 100, 65, 100
    pooled = (k1 + k2) / (n1 + n2)
    z = (k2 / n2 - k1 / n1) / math.sqrt(pooled * (1 - pooled) * (2 / 100))
    assert two_proportion_test(k1, n1, k2, n2, method="z") == pytest.approx(st.norm.cdf(z))
    assert two_proportion_test(k1, n1, k2, n2, method="z", alternative="two-sided") == pytest.approx(2 * st.norm.cdf(z))
    assert two_proportion_test(5, 5, 5, 5, method="z") == 1.0
    with pytest.raises(ValueError):
        two_proportion_test(1, 2, 1, 2, method="bogus")


def test_paired_bootstrap_ratio_one_sided():
    from sbgrasp.trials.stats import paired_bootstrap_ratio

    # B worse on every scene: no resample has B >= A
    diff, lo, hi, p = paired_bootstrap_ratio([4, 4, 4, 4], [5, 5, 5, 5], [1, 1, 1, 1], [5, 5, 5, 5],
                                             alternative="less")
    assert diff == pytest.approx(-0.6) and p == 0.0 and hi < 0
    assert paired_bootstrap_ratio([4] * 4, [5] * 4, [1] * 4, [5] * 4, alternative="greater")[3] == 1.0
    # identical runs: no evidence either way
    assert paired_bootstrap_ratio([2, 3], [4, 4], [2, 3], [4, 4], alternative="less")[3] == 1.0
    # the one-sided p and the interval come from the same resamples: p < 0.025 <=> upper bound < 0
    rng = np.random.default_rng(5)
    for _ in range(20):
        den = rng.integers(3, 9, size=12)
        a, b = rng.binomial(den, 0.6), rng.binomial(den, 0.45)
        _, lo, hi, p = paired_bootstrap_ratio(a, den, b, den, alternative="less")
        two = paired_bootstrap_ratio(a, den, b, den)[3]
        assert (hi < 0) == (two < 0.05)
        assert p <= two
    with pytest.raises(ValueError):
        paired_bootstrap_ratio([1], [2], [1, 2], [2, 2])
    with pytest.raises(ValueError):
        paired_bootstrap_ratio([1], [2], [1], [2], alternative="sideways")


def test_paired_bootstrap_ratio_one_sided_is_calibrated_under_the_null():
    """With 10 scenes (the size of the ci suite's clutter figures) an unchanged detector is judged
    worse at alpha 0.05 about 5 % of the time, not much more (bootstraps of few units can be liberal)."""
    from sbgrasp.trials.stats import paired_bootstrap_ratio

    rng = np.random.default_rng(3)
    ps = []
    for _ in range(300):
        den = rng.integers(3, 9, size=10)
        rate = rng.uniform(0.2, 0.9, size=10)  # scenes differ, the runs do not
        ps.append(paired_bootstrap_ratio(rng.binomial(den, rate), den, rng.binomial(den, rate), den,
                                         n_boot=2000, alternative="less")[3])
    assert 0.02 <= np.mean(np.array(ps) < 0.05) <= 0.10


def test_holm_adjust_known_values():
    from sbgrasp.trials.stats import holm_adjust

    adj = holm_adjust([0.01, 0.04, 0.03, None])
    assert adj[3] is None
    assert adj[0] == pytest.approx(0.03) and adj[2] == pytest.approx(0.06) and adj[1] == pytest.approx(0.06)
    assert holm_adjust([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_bootstrap_interval_and_p_agree():
    rng = np.random.default_rng(0)
    for shift in (0.0, 0.05, 0.1, 0.2, 0.4):
        a = rng.normal(0, 0.5, 40)
        b = a + shift + rng.normal(0, 0.5, 40)
        _, lo, hi, p = paired_bootstrap(a, b, seed=1)
        assert (lo > 0 or hi < 0) == (p < 0.05)


def test_mcnemar_ci_agrees_with_the_exact_test():
    from sbgrasp.trials.stats import mcnemar_exact, mcnemar_exact_ci

    for b, c in [(16, 37), (10, 12), (0, 6), (3, 0), (5, 15), (20, 21)]:
        lo, hi = mcnemar_exact_ci(b, c, 120)
        assert lo <= (c - b) / 120 <= hi
        assert (lo > 0 or hi < 0) == (mcnemar_exact(b, c) < 0.05)
    assert mcnemar_exact_ci(0, 0, 10) == (0.0, 0.0)


def test_sign_flip_with_one_nonzero_difference():
    from sbgrasp.trials.stats import sign_flip_p

    assert sign_flip_p([0.0, -1.0, 0.0]) == 0.5
    assert sign_flip_p([0.0, 2.0]) == 1.0
    assert sign_flip_p([0.0, 2.0], alternative="greater") == 0.5
    assert sign_flip_p([3.0], alternative="two-sided") == 1.0
    assert sign_flip_p([-1.0, -2.0, -3.0]) == pytest.approx(1 / 8)


# ----------------------------------------------------------------------------- McNemar power


def test_mcnemar_power_matches_simulation():
    """The exact power agrees with simulated paired trials run through the same test."""
    rng = np.random.default_rng(0)
    n, p_a, p_b, reps = 60, 0.7, 0.85, 3000
    for coupling in ("independent", "nested"):
        u = rng.random((reps, n))
        a = u < p_a if coupling == "nested" else rng.random((reps, n)) < p_a
        b = u < p_b
        for test, fn in (("exact", mcnemar_exact), ("midp", mcnemar_midp)):
            rejected = [fn(int((ai & ~bi).sum()), int((bi & ~ai).sum())) < 0.05 for ai, bi in zip(a, b)]
            assert abs(np.mean(rejected) - mcnemar_power(p_a, p_b, n, coupling=coupling, test=test)) < 0.03


def test_mcnemar_power_level_bounds_and_errors():
    assert mcnemar_power(0.8, 0.8, 108, test="exact") <= 0.05          # the exact test keeps its level
    assert 0.03 < mcnemar_power(0.8, 0.8, 108) <= 0.06                  # mid-p: close to it
    assert mcnemar_power(0.7, 0.85, 60) > mcnemar_power(0.7, 0.85, 60, test="exact")
    with pytest.raises(ValueError, match="test must"):
        mcnemar_power(0.5, 0.6, 10, test="asymptotic")
    assert mcnemar_power(0.8, 0.8, 108, coupling="nested") == 0.0
    powers = [mcnemar_power(0.7, 0.7 + d, 108) for d in (0.05, 0.10, 0.15, 0.20)]
    assert powers == sorted(powers) and powers[-1] > 0.9
    assert mcnemar_power(0.9, 0.96, 108, coupling="nested") > mcnemar_power(0.9, 0.96, 108)
    assert mcnemar_power(0.9, 0.96, 108) == pytest.approx(mcnemar_power(0.96, 0.9, 108))
    with pytest.raises(ValueError, match="coupling"):
        mcnemar_power(0.5, 0.6, 10, coupling="paired")
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        mcnemar_power(0.95, 1.05, 10)
    with pytest.raises(ValueError, match="n must"):
        mcnemar_power(0.5, 0.6, 0)


def test_mcnemar_midp_and_its_interval_agree():
    """The mid-p interval excludes 0 exactly when the two-sided mid-p is below 0.05."""
    from sbgrasp.trials.stats import mcnemar_midp_ci

    assert mcnemar_midp(0, 0) == 1.0 and mcnemar_midp(5, 5) == 1.0
    assert mcnemar_midp(0, 5) == pytest.approx(2 * 0.5 / 32)
    assert mcnemar_midp(3, 12) < mcnemar_exact(3, 12)
    for b in range(0, 14):
        for c in range(0, 14):
            if b + c == 0:
                continue
            lo, hi = mcnemar_midp_ci(b, c, 100)
            assert lo <= (c - b) / 100 <= hi
            p = mcnemar_midp(b, c)
            if abs(p - 0.05) > 1e-6:
                assert (lo > 0 or hi < 0) == (p < 0.05), (b, c, p, lo, hi)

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


def test_wilson_is_scipys_wilson_interval():
    from scipy.stats import binomtest

    for n in (1, 2, 7, 30, 60, 240, 258):
        for k in range(n + 1):
            for conf in (0.95, 0.9):
                ci = binomtest(k, n).proportion_ci(confidence_level=conf, method="wilson")
                want = (0.0 if k == 0 else float(ci.low), 1.0 if k == n else float(ci.high))
                assert wilson_interval(k, n, confidence=conf) == pytest.approx(want, abs=1e-15, rel=0)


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


def test_holm_adjust_known_values():
    from sbgrasp.trials.stats import holm_adjust

    adj = holm_adjust([0.01, 0.04, 0.03, None])
    assert adj[3] is None
    assert adj[0] == pytest.approx(0.03) and adj[2] == pytest.approx(0.06) and adj[1] == pytest.approx(0.06)
    assert holm_adjust([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_mcnemar_ci_agrees_with_the_exact_test():
    from sbgrasp.trials.stats import mcnemar_exact, mcnemar_exact_ci

    for b, c in [(16, 37), (10, 12), (0, 6), (3, 0), (5, 15), (20, 21)]:
        lo, hi = mcnemar_exact_ci(b, c, 120)
        assert lo <= (c - b) / 120 <= hi
        assert (lo > 0 or hi < 0) == (mcnemar_exact(b, c) < 0.05)
    assert mcnemar_exact_ci(0, 0, 10) == (0.0, 0.0)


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

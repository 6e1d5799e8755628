"""Every statistic sbgrasp reports: proportion intervals, paired tests, bootstrap, multiple testing.

scipy provides what it has (Wilson interval and exact binomial / McNemar tests through
``binomtest``, Fisher's test, sign-flip permutation tests through ``permutation_test``); this
module adds what it lacks: paired bootstraps of pooled ratios over clusters (scenes; the one
paired per-scene test of clutter SR / SCR everywhere) and Holm's step-down adjustment.
A bootstrap interval and its p-value always come from the same resamples (percentile method).

Conventions: a *difference* is always ``B - A`` (B is the run being judged
against A, e.g. the full detector against the baseline). Bootstrap functions
resample *paired units* (trials or scenes) with replacement, are deterministic
under ``seed`` and vectorised (10,000 resamples of a few hundred units take
milliseconds).
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import Callable

import numpy as np

_NORMAL = NormalDist()

__all__ = [
    "wilson_interval",
    "mcnemar_exact",
    "paired_bootstrap",
    "paired_bootstrap_ratio",
    "bootstrap_ratio_ci",
    "two_proportion_test",
    "mcnemar_one_sided",
    "mcnemar_exact_ci",
    "mcnemar_power",
    "mcnemar_resolvable",
    "sign_flip_p",
    "holm_adjust",
]


def _z(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    return _NORMAL.inv_cdf(0.5 + confidence / 2.0)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion ``successes / n``.

    ``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``, z the two-sided
    normal quantile. Unlike the Wald interval it stays inside [0, 1] and keeps
    near-nominal coverage for small n and rates near 0 or 1 (typical of grasp
    trials). ``n == 0`` gives the uninformative ``(0.0, 1.0)``.
    Example: 8 / 10 -> (0.4902, 0.9433).
    """
    successes, n = int(successes), int(n)
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    _z(confidence)  # validates
    if n == 0:
        return (0.0, 1.0)
    from scipy.stats import binomtest

    ci = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    lo = 0.0 if successes == 0 else max(0.0, float(ci.low))
    hi = 1.0 if successes == n else min(1.0, float(ci.high))
    return (lo, hi)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar test on the discordant pairs of a paired binary outcome.

    ``b``: pairs where A succeeded and B failed; ``c``: A failed and B succeeded.
    Under H0 (same success probability) ``b ~ Binomial(b + c, 1/2)``; the p-value
    is ``min(1, 2 * P(X <= min(b, c)))``, identical to
    ``scipy.stats.binomtest(b, b + c, 0.5).pvalue``. ``b + c == 0`` gives 1.0.
    """
    b, c = int(b), int(c)
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got b={b}, c={c}")
    if b + c == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(b, b + c, 0.5).pvalue)


def mcnemar_exact_ci(b: int, c: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Interval for the paired difference of success rates (B - A) that goes with :func:`mcnemar_exact`:
    conditional on the ``b + c`` discordant pairs of ``n`` pairs, the exact (Clopper-Pearson)
    interval of ``c / (b + c)`` mapped to ``(b + c) / n * (2 pi - 1)``. It excludes 0 exactly when
    the two-sided exact McNemar p is below ``1 - confidence``. No discordant pairs: (0, 0)."""
    b, c, n = int(b), int(c), int(n)
    if b + c == 0 or n == 0:
        return (0.0, 0.0)
    from scipy.stats import binomtest

    ci = binomtest(c, b + c).proportion_ci(confidence_level=confidence, method="exact")
    scale = (b + c) / n
    return (scale * (2.0 * float(ci.low) - 1.0), scale * (2.0 * float(ci.high) - 1.0))


def mcnemar_power(p_a: float, p_b: float, n: int, alpha: float = 0.05,
                  coupling: str = "independent") -> float:
    """Probability that the two-sided exact McNemar test (:func:`mcnemar_exact`) rejects at ``alpha``
    when A and B succeed with probabilities ``p_a`` / ``p_b`` on ``n`` paired trials. Exact: the
    number of discordant pairs is ``Binomial(n, q)`` and, given it, the pairs that favour B are
    binomial too. ``coupling`` sets how the two outcomes of a pair go together, which the rates
    alone do not fix: ``"independent"`` (most discordant pairs, the lower bound of the power for
    positively correlated detectors) or ``"nested"`` (one detector succeeds wherever the other
    does: fewest discordant pairs, the upper bound)."""
    from scipy.stats import binom

    if not (0.0 <= p_a <= 1.0 and 0.0 <= p_b <= 1.0):
        raise ValueError(f"success probabilities must lie in [0, 1], got {p_a}, {p_b}")
    if int(n) < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if coupling == "independent":
        a_only, b_only = p_a * (1.0 - p_b), p_b * (1.0 - p_a)
    elif coupling == "nested":
        a_only, b_only = max(p_a - p_b, 0.0), max(p_b - p_a, 0.0)
    else:
        raise ValueError(f"coupling must be 'independent' or 'nested', got {coupling!r}")
    q = a_only + b_only
    if q <= 0.0:
        return 0.0
    n = int(n)
    d = np.arange(1, n + 1)
    # the two-sided exact test rejects a split (c, d - c) iff min(c, d - c) <= k_d, with k_d the
    # largest c of 2 * P(X <= c) < alpha, X ~ Binomial(d, 1/2) (-1: no split of d pairs rejects)
    k = binom.ppf(alpha / 2.0, d, 0.5).astype(np.int64) - 1
    k = np.where(binom.cdf(k + 1, d, 0.5) < alpha / 2.0, k + 1, k)   # guard ppf's float edge
    r = b_only / q
    reject = np.where(k >= 0, binom.cdf(k, d, r) + binom.sf(d - k - 1, d, r), 0.0)
    return float(np.sum(binom.pmf(d, n, q) * reject))


def mcnemar_resolvable(p_a: float, n: int, power: float = 0.8, alpha: float = 0.05,
                       coupling: str = "independent", tol: float = 0.0025) -> dict:
    """The smallest differences of success rate that ``n`` paired trials resolve with probability
    ``power`` (:func:`mcnemar_power`, exact McNemar at ``alpha``) from a reference rate ``p_a``:
    ``{"up": d or None, "down": d or None}`` for B better / worse by ``d`` (a fraction, to within
    ``tol``); None where no difference that keeps the rate in [0, 1] reaches ``power``."""
    if not 0.0 < power < 1.0:
        raise ValueError(f"power must lie in (0, 1), got {power}")
    out = {}
    for name, sign in (("up", 1.0), ("down", -1.0)):
        room = (1.0 - p_a) if sign > 0 else p_a
        if room <= 0.0 or mcnemar_power(p_a, p_a + sign * room, n, alpha, coupling) < power:
            out[name] = None
            continue
        lo, hi = 0.0, room             # power(lo) < target <= power(hi); power rises with d
        while hi - lo > tol:
            mid = 0.5 * (lo + hi)
            if mcnemar_power(p_a, p_a + sign * mid, n, alpha, coupling) >= power:
                hi = mid
            else:
                lo = mid
        out[name] = hi
    return out


def mcnemar_one_sided(b: int, c: int) -> float:
    """One-sided exact McNemar: P(at least ``b`` of the ``b + c`` discordant pairs go against B | no change).
    ``b``: A succeeded, B failed; ``c``: A failed, B succeeded. 1.0 without discordant pairs."""
    b, c = int(b), int(c)
    if b + c == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(b, b + c, 0.5, alternative="greater").pvalue)


def sign_flip_p(diffs, alternative: str = "less", n_resamples: int = 20000, seed: int = 0) -> float:
    """Paired sign-flip permutation test of the mean of per-unit differences ``diffs`` (B - A).

    ``alternative="less"``: H1 "B is lower"; "greater"; "two-sided". Exact (every sign pattern)
    up to 2^14 patterns, else ``n_resamples`` seeded random patterns (scipy's permutation_test).
    Zero differences carry no information and are dropped; none left gives 1.0.
    """
    from scipy.stats import permutation_test

    d = np.asarray([x for x in diffs if x != 0.0], dtype=np.float64)
    if len(d) == 0:
        return 1.0
    if len(d) == 1:  # two sign patterns (scipy needs two observations)
        if alternative == "two-sided":
            return 1.0
        against = d[0] < 0 if alternative == "less" else d[0] > 0
        return 0.5 if against else 1.0
    res = permutation_test((d,), lambda x, axis=-1: np.mean(x, axis=axis), permutation_type="samples",
                           alternative=alternative, n_resamples=max(n_resamples, 2 ** min(len(d), 14)),
                           random_state=seed, vectorized=True)
    return float(min(1.0, res.pvalue))


def holm_adjust(pvalues) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error control for a suite of tests);
    None entries stay None and are not counted."""
    idx = [i for i, p in enumerate(pvalues) if p is not None]
    m = len(idx)
    out: list = [None] * len(pvalues)
    running = 0.0
    for rank, i in enumerate(sorted(idx, key=lambda i: pvalues[i])):
        running = max(running, min(1.0, (m - rank) * float(pvalues[i])))
        out[i] = running
    return out


def _resample_indices(n: int, n_boot: int, seed: int) -> np.ndarray:
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    rng = np.random.default_rng(seed)
    return rng.integers(0, n, size=(n_boot, n))


def _percentile_ci(boot: np.ndarray, confidence: float) -> tuple[float, float]:
    _z(confidence)  # validates
    boot = boot[np.isfinite(boot)]
    if boot.size == 0:
        return (math.nan, math.nan)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(boot, [alpha, 1.0 - alpha])
    return (float(lo), float(hi))


def _percentile_p(boot: np.ndarray, observed: float, alternative: str = "two-sided") -> float:
    """Bootstrap p-value for H0 "difference = 0", from the same resamples as the percentile
    interval. Two-sided: twice the smaller share of resamples on either side of 0, so that the 95 %
    interval excludes 0 exactly when p < 0.05 (the shift method used before could disagree with
    it); "less" (H1: B < A): the share of resamples >= 0, so that the one-sided 95 % upper bound is
    below 0 exactly when p < 0.05; "greater": the share <= 0."""
    if alternative not in ("two-sided", "less", "greater"):
        raise ValueError(f"alternative must be 'two-sided', 'less' or 'greater', got {alternative!r}")
    boot = boot[np.isfinite(boot)]
    if boot.size == 0 or not math.isfinite(observed):
        return math.nan
    if observed == 0.0 and np.all(boot == 0.0):
        return 1.0
    below = np.count_nonzero(boot <= 0.0) / boot.size
    above = np.count_nonzero(boot >= 0.0) / boot.size
    if alternative == "less":
        return float(above)
    if alternative == "greater":
        return float(below)
    return float(min(1.0, 2.0 * min(below, above)))


def _apply_stat(stat: Callable, x: np.ndarray) -> np.ndarray:
    """stat over the last axis of a (n_boot, n) array; vectorised when stat takes ``axis``."""
    try:
        out = np.asarray(stat(x, axis=1), dtype=np.float64)
        if out.shape == (x.shape[0],):
            return out
    except TypeError:
        pass
    return np.array([float(stat(row)) for row in x])


def paired_bootstrap(
    a_values,
    b_values,
    stat: Callable = np.mean,
    n_boot: int = 10000,
    seed: int = 0,
    confidence: float = 0.95,
) -> tuple[float, float, float, float]:
    """Paired bootstrap of ``stat(b) - stat(a)`` over units (scenes / trials).

    ``a_values[i]`` and ``b_values[i]`` belong to the same unit; units are
    resampled with replacement (the same indices for A and B, keeping the
    pairing). Returns ``(diff, ci_lo, ci_hi, p_two_sided)``: the observed
    difference, the percentile confidence interval and a two-sided p-value for
    "no difference" (from the same resamples as the interval, see :func:`_percentile_p`). ``stat`` is any
    reducer; one accepting ``axis=`` (numpy's) is vectorised.
    """
    a = np.asarray(a_values, dtype=np.float64).reshape(-1)
    b = np.asarray(b_values, dtype=np.float64).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"paired values need equal lengths, got {a.size} and {b.size}")
    if a.size == 0:
        raise ValueError("paired_bootstrap needs at least one pair")
    diff = float(stat(b)) - float(stat(a))
    idx = _resample_indices(a.size, n_boot, seed)
    boot = _apply_stat(stat, b[idx]) - _apply_stat(stat, a[idx])
    lo, hi = _percentile_ci(boot, confidence)
    return (diff, lo, hi, _percentile_p(boot, diff))


def _ratio_rows(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    n = num.sum(axis=-1)
    d = den.sum(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(d > 0, n / np.where(d > 0, d, 1.0), np.nan)


def _as_units(*arrays):
    out = [np.asarray(x, dtype=np.float64).reshape(-1) for x in arrays]
    if len({x.size for x in out}) != 1:
        raise ValueError(f"per-unit arrays need equal lengths, got {[x.size for x in out]}")
    if out[0].size == 0:
        raise ValueError("need at least one unit")
    for x in out[1::2]:
        if np.any(x < 0):
            raise ValueError("denominators must be >= 0")
    return out


def paired_bootstrap_ratio(
    num_a,
    den_a,
    num_b,
    den_b,
    n_boot: int = 10000,
    seed: int = 0,
    confidence: float = 0.95,
    alternative: str = "two-sided",
) -> tuple[float, float, float, float]:
    """Paired bootstrap of a difference of pooled ratios, ``sum(num_b)/sum(den_b) - sum(num_a)/sum(den_a)``:
    the one paired per-scene test of clutter SR / SCR (``sbgrasp compare``, the Table 3 scripts
    and ``sbgrasp bench check`` all use it).

    Each unit (scene) has a numerator and denominator per run, e.g. SR pooled over
    scenes (successes / attempts) or SCR (objects removed / objects placed). Units
    are resampled with replacement, the same indices for both runs. Resamples
    whose pooled denominator is 0 in either run are dropped. Returns
    ``(diff, ci_lo, ci_hi, p)`` as :func:`paired_bootstrap`; ``alternative`` ("two-sided",
    "less": H1 B < A, "greater") chooses the p-value (see :func:`_percentile_p`), the interval is
    the two-sided percentile interval either way.
    """
    na, da, nb, db = _as_units(num_a, den_a, num_b, den_b)
    diff = float(_ratio_rows(nb, db) - _ratio_rows(na, da))
    idx = _resample_indices(na.size, n_boot, seed)
    boot = _ratio_rows(nb[idx], db[idx]) - _ratio_rows(na[idx], da[idx])
    lo, hi = _percentile_ci(boot, confidence)
    return (diff, lo, hi, _percentile_p(boot, diff, alternative))


def bootstrap_ratio_ci(
    num,
    den,
    n_boot: int = 10000,
    seed: int = 0,
    confidence: float = 0.95,
) -> tuple[float, float, float]:
    """Cluster bootstrap interval of one pooled ratio ``sum(num) / sum(den)`` over units.

    Attempts and objects within a scene are not independent; resampling whole
    scenes gives an interval that accounts for that clustering (the Wilson interval
    on pooled counts does not). Returns ``(ratio, ci_lo, ci_hi)``.
    """
    num, den = _as_units(num, den)
    ratio = float(_ratio_rows(num, den))
    idx = _resample_indices(num.size, n_boot, seed)
    lo, hi = _percentile_ci(_ratio_rows(num[idx], den[idx]), confidence)
    return (ratio, lo, hi)


def two_proportion_test(
    k_ref: int,
    n_ref: int,
    k_new: int,
    n_new: int,
    alternative: str = "less",
    method: str = "fisher",
) -> float:
    """One-sided test that a success rate changed from a reference run to a new run.

    ``alternative="less"`` (the regression check): H1 is "the new rate is lower
    than the reference rate"; ``"greater"``: higher; ``"two-sided"``.
    ``method="fisher"`` (default): Fisher's exact test on the 2x2 table
    ``[[k_new, n_new - k_new], [k_ref, n_ref - k_ref]]`` (conditional on the
    margins; exact and conservative, valid for small counts). ``method="z"``:
    the pooled two-proportion z-test (normal approximation; fine for large n).
    Returns the p-value; 1.0 when either run has no trials.
    """
    k_ref, n_ref, k_new, n_new = (int(x) for x in (k_ref, n_ref, k_new, n_new))
    for k, n in ((k_ref, n_ref), (k_new, n_new)):
        if n < 0 or k < 0 or k > n:
            raise ValueError(f"need 0 <= successes <= n, got {k}/{n}")
    if alternative not in ("less", "greater", "two-sided"):
        raise ValueError(f"alternative must be 'less', 'greater' or 'two-sided', got {alternative!r}")
    if n_ref == 0 or n_new == 0:
        return 1.0
    if method == "fisher":
        from scipy.stats import fisher_exact

        table = [[k_new, n_new - k_new], [k_ref, n_ref - k_ref]]
        return float(fisher_exact(table, alternative=alternative).pvalue)
    if method == "z":
        pooled = (k_ref + k_new) / (n_ref + n_new)
        se = math.sqrt(pooled * (1 - pooled) * (1 / n_ref + 1 / n_new))
        diff = k_new / n_new - k_ref / n_ref
        if se == 0.0:  # both rates 0 or both 1: no evidence of a change
            return 1.0
        z = diff / se
        if alternative == "less":
            return _NORMAL.cdf(z)
        if alternative == "greater":
            return _NORMAL.cdf(-z)
        return min(1.0, 2 * _NORMAL.cdf(-abs(z)))
    raise ValueError(f"method must be 'fisher' or 'z', got {method!r}")

"""Statistics for grasp trials: proportion intervals, paired tests, bootstrap (numpy; scipy only for Fisher).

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
    if n == 0:
        return (0.0, 1.0)
    z = _z(confidence)
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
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
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1))  # exact integer arithmetic
    return float(min(1.0, 2 * tail / 2**n))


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


def _shift_p(boot: np.ndarray, observed: float) -> float:
    """Two-sided bootstrap p-value for H0 "difference = 0" by the shift method: the
    bootstrap distribution centred on 0 stands for the null; p is the share of
    centred resamples at least as extreme as the observation, ``(1 + k) / (1 + B)``."""
    boot = boot[np.isfinite(boot)]
    if boot.size == 0 or not math.isfinite(observed):
        return math.nan
    if observed == 0.0:
        return 1.0
    centred = boot - observed
    k = int(np.count_nonzero(np.abs(centred) >= abs(observed) - 1e-12))
    return float(min(1.0, (1 + k) / (1 + boot.size)))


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
    "no difference" (shift method, see :func:`_shift_p`). ``stat`` is any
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
    return (diff, lo, hi, _shift_p(boot, diff))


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
) -> tuple[float, float, float, float]:
    """Paired bootstrap of a difference of pooled ratios, ``sum(num_b)/sum(den_b) - sum(num_a)/sum(den_a)``.

    Each unit (scene) has a numerator and denominator per run, e.g. SR pooled over
    scenes (successes / attempts) or SCR (objects removed / objects placed). Units
    are resampled with replacement, the same indices for both runs. Resamples
    whose pooled denominator is 0 in either run are dropped. Returns
    ``(diff, ci_lo, ci_hi, p_two_sided)`` as :func:`paired_bootstrap`.
    """
    na, da, nb, db = _as_units(num_a, den_a, num_b, den_b)
    diff = float(_ratio_rows(nb, db) - _ratio_rows(na, da))
    idx = _resample_indices(na.size, n_boot, seed)
    boot = _ratio_rows(nb[idx], db[idx]) - _ratio_rows(na[idx], da[idx])
    lo, hi = _percentile_ci(boot, confidence)
    return (diff, lo, hi, _shift_p(boot, diff))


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

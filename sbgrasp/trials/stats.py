"""Every statistic sbgrasp reports: proportion intervals, paired tests, power, multiple testing.

scipy provides what it has (Wilson interval and the binomial distribution behind the McNemar
tests, Fisher's test); this module adds what it lacks: the mid-p McNemar test and its interval
(isolated SR), the paired unit-swap permutation test of a difference of pooled ratios
(:func:`paired_permutation_test`: the one paired test of clutter SR / SCR over scenes and of AP
over piles, everywhere) with its test-inversion interval, the exact power of the McNemar tests,
Holm's step-down adjustment, and a cluster bootstrap interval of one run's pooled ratio.
A permutation interval and its p-value always come from the same swap patterns.

Conventions: a *difference* is always ``B - A`` (B is the run being judged against A, e.g. the
full detector against the baseline). Resampling and permutation functions are deterministic
under ``seed`` and vectorised. ``benchmarks/bench_calibration.py`` measures each paired test's
rejection rate under the null.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

_NORMAL = NormalDist()

__all__ = [
    "wilson_interval",
    "mcnemar_exact",
    "bootstrap_ratio_ci",
    "two_proportion_test",
    "mcnemar_one_sided",
    "mcnemar_midp",
    "mcnemar_midp_one_sided",
    "mcnemar_midp_ci",
    "mcnemar_exact_ci",
    "mcnemar_power",
    "mcnemar_resolvable",
    "holm_adjust",
    "PermutationResult",
    "paired_permutation_test",
    "cluster_means",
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
    z = _z(confidence)  # validates
    if n == 0:
        return (0.0, 1.0)
    # Newcombe (1998) method 3, in the arithmetic of scipy.stats.binomtest(...).proportion_ci(
    # method="wilson") (within 1e-15 of it: tests/test_trial_stats.py), without importing
    # scipy.stats (about half a second of every short run's summary)
    p = successes / n
    denom = 2 * (n + z ** 2)
    centre = (2 * n * p + z ** 2) / denom
    delta = z / denom * math.sqrt(4 * n * p * (1 - p) + z ** 2)
    lo = 0.0 if successes == 0 else max(0.0, centre - delta)
    hi = 1.0 if successes == n else min(1.0, centre + delta)
    return (lo, hi)


def newcombe_interval(k_a: int, n_a: int, k_b: int, n_b: int, confidence: float = 0.95) -> tuple[float, float]:
    """Interval for ``k_a/n_a - k_b/n_b`` of two INDEPENDENT runs (different trials, e.g. SR on
    one object set minus SR on another): Newcombe's hybrid score method (1998, method 10) from
    the two Wilson intervals, ``d - sqrt((p_a-l_a)^2 + (u_b-p_b)^2)`` to
    ``d + sqrt((u_a-p_a)^2 + (p_b-l_b)^2)``. Paired runs use McNemar instead.
    Example (Newcombe 1998, table II): 56/70 - 48/80 -> (0.0524, 0.3339).
    """
    if n_a <= 0 or n_b <= 0:
        raise ValueError(f"need trials in both runs, got n_a={n_a}, n_b={n_b}")
    pa, pb = k_a / n_a, k_b / n_b
    la, ua = wilson_interval(k_a, n_a, confidence)
    lb, ub = wilson_interval(k_b, n_b, confidence)
    d = pa - pb
    return (d - math.sqrt((pa - la) ** 2 + (ub - pb) ** 2), d + math.sqrt((ua - pa) ** 2 + (pb - lb) ** 2))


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


def _midp_tails(c: int, d: int, pi: float) -> tuple[float, float]:
    """Mid-p tails of X ~ Binomial(d, pi) at c: ``(P(X < c) + P(X = c) / 2, P(X > c) + P(X = c) / 2)``."""
    from scipy.stats import binom

    at = float(binom.pmf(c, d, pi))
    return float(binom.cdf(c - 1, d, pi)) + 0.5 * at, float(binom.sf(c, d, pi)) + 0.5 * at


def mcnemar_midp(b: int, c: int) -> float:
    """Two-sided mid-p McNemar test: the exact conditional test with the observed split counted at
    half weight, ``2 * min(P(X < c) + P(X = c)/2, P(X > c) + P(X = c)/2)``, X ~ Binomial(b + c, 1/2).
    The exact test (:func:`mcnemar_exact`) rejects in far fewer than alpha of null comparisons at
    the few discordant pairs grasp trials have (2.8 % at alpha 0.05 in
    ``benchmarks/bench_calibration.py``); the mid-p test keeps close to alpha and is the one
    Fagerland, Lydersen and Laake (BMC Med. Res. Methodol. 13:91, 2013) recommend.
    ``b + c == 0`` gives 1.0."""
    b, c = int(b), int(c)
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got b={b}, c={c}")
    if b + c == 0:
        return 1.0
    lo, hi = _midp_tails(c, b + c, 0.5)
    return float(min(1.0, 2.0 * min(lo, hi)))


def mcnemar_midp_one_sided(b: int, c: int) -> float:
    """One-sided mid-p McNemar, H1 "B is worse": ``P(X > b) + P(X = b)/2``, X ~ Binomial(b + c, 1/2)
    the losses of B (``b``: A succeeded, B failed). 1.0 without discordant pairs."""
    b, c = int(b), int(c)
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got b={b}, c={c}")
    if b + c == 0:
        return 1.0
    return float(min(1.0, _midp_tails(b, b + c, 0.5)[1]))


def mcnemar_midp_ci(b: int, c: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Interval for the paired difference (B - A) that goes with :func:`mcnemar_midp`: the mid-p
    interval of ``pi = c / (b + c)`` (each tail of the mid-p test at ``(1 - confidence) / 2``),
    mapped to ``(b + c) / n * (2 pi - 1)``. It excludes 0 exactly when the two-sided mid-p is below
    ``1 - confidence``. No discordant pairs: (0, 0)."""
    b, c, n = int(b), int(c), int(n)
    if b + c == 0 or n == 0:
        return (0.0, 0.0)
    half = (1.0 - confidence) / 2.0
    d = b + c

    def solve(tail: int) -> float:      # the pi where that mid-p tail equals `half` (monotone in pi)
        lo, hi = 0.0, 1.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            value = _midp_tails(c, d, mid)[tail]
            # the upper tail P(X > c) rises with pi, the lower P(X < c) falls
            if (value < half) == (tail == 1):
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    pi_lo = 0.0 if c == 0 else solve(1)
    pi_hi = 1.0 if c == d else solve(0)
    scale = d / n
    return (scale * (2.0 * pi_lo - 1.0), scale * (2.0 * pi_hi - 1.0))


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
                  coupling: str = "independent", test: str = "midp") -> float:
    """Probability that the two-sided exact McNemar test (:func:`mcnemar_exact`) rejects at ``alpha``
    when A and B succeed with probabilities ``p_a`` / ``p_b`` on ``n`` paired trials. Exact: the
    number of discordant pairs is ``Binomial(n, q)`` and, given it, the pairs that favour B are
    binomial too. ``coupling`` sets how the two outcomes of a pair go together, which the rates
    alone do not fix: ``"independent"`` (most discordant pairs, the lower bound of the power for
    positively correlated detectors) or ``"nested"`` (one detector succeeds wherever the other
    does: fewest discordant pairs, the upper bound). ``test``: ``"midp"`` (:func:`mcnemar_midp`,
    the shipped test) or ``"exact"`` (:func:`mcnemar_exact`)."""
    from scipy.stats import binom

    if test not in ("midp", "exact"):
        raise ValueError(f"test must be 'midp' or 'exact', got {test!r}")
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
    if test == "midp":  # the largest c with P(X < c) + P(X = c) / 2 < alpha / 2 (X <= d / 2)
        k = k + 1
        midp = binom.cdf(k - 1, d, 0.5) + 0.5 * binom.pmf(k, d, 0.5)
        k = np.where((midp < alpha / 2.0) & (k < d / 2.0), k, k - 1)
    r = b_only / q
    reject = np.where(k >= 0, binom.cdf(k, d, r) + binom.sf(d - k - 1, d, r), 0.0)
    return float(np.sum(binom.pmf(d, n, q) * reject))


def mcnemar_resolvable(p_a: float, n: int, power: float = 0.8, alpha: float = 0.05,
                       coupling: str = "independent", tol: float = 0.0025, test: str = "midp") -> dict:
    """The smallest differences of success rate that ``n`` paired trials resolve with probability
    ``power`` (:func:`mcnemar_power`, exact McNemar at ``alpha``) from a reference rate ``p_a``:
    ``{"up": d or None, "down": d or None}`` for B better / worse by ``d`` (a fraction, to within
    ``tol``); None where no difference that keeps the rate in [0, 1] reaches ``power``."""
    if not 0.0 < power < 1.0:
        raise ValueError(f"power must lie in (0, 1), got {power}")
    out = {}
    for name, sign in (("up", 1.0), ("down", -1.0)):
        room = (1.0 - p_a) if sign > 0 else p_a
        if room <= 0.0 or mcnemar_power(p_a, p_a + sign * room, n, alpha, coupling, test) < power:
            out[name] = None
            continue
        lo, hi = 0.0, room             # power(lo) < target <= power(hi); power rises with d
        while hi - lo > tol:
            mid = 0.5 * (lo + hi)
            if mcnemar_power(p_a, p_a + sign * mid, n, alpha, coupling, test) >= power:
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


@dataclass(frozen=True)
class PermutationResult:
    """A :func:`paired_permutation_test`: ``diff`` (B - A of the pooled ratios), two-sided (or
    one-sided, ``alternative``) ``p``, ``ci`` (test inversion at ``confidence``), ``method``
    ("exact": every one of the 2^n swap patterns; "monte carlo": ``n_patterns`` seeded random
    ones, the identity counted, ``p_mc_se`` the Monte Carlo standard error of p), ``n_units``
    (units with a non-empty denominator in both runs) and ``resolvable`` (the smallest |B - A|
    found with probability ``power`` at ``alpha``: ``(z_{1-alpha/2} + z_power)`` times the standard
    deviation of the swap distribution, a normal approximation)."""

    diff: float
    p: float
    ci: tuple[float, float]
    method: str
    n_patterns: int
    p_mc_se: float
    n_units: int
    resolvable: float
    confidence: float = 0.95
    alternative: str = "two-sided"

    def to_dict(self) -> dict:
        return {"diff": self.diff, "p": self.p, "ci95" if self.confidence == 0.95 else "ci": list(self.ci),
                "confidence": self.confidence, "test": f"paired unit-swap permutation ({self.method})",
                "method": self.method, "n_patterns": self.n_patterns, "p_mc_se": self.p_mc_se,
                "n_units": self.n_units, "resolvable_80": self.resolvable, "alternative": self.alternative}


EXACT_MAX_UNITS = 16


def _swap_patterns(n: int, n_resamples: int, seed: int, exact_max_units: int) -> tuple[np.ndarray, str]:
    """Boolean (patterns, n) swap masks: all 2^n when ``n <= exact_max_units`` ("exact"), else the
    identity and ``n_resamples - 1`` seeded random masks ("monte carlo")."""
    if n <= exact_max_units:
        codes = np.arange(2 ** n, dtype=np.int64)[:, None]
        return ((codes >> np.arange(n, dtype=np.int64)) & 1).astype(bool), "exact"
    if n_resamples < 2:
        raise ValueError(f"n_resamples must be >= 2, got {n_resamples}")
    rng = np.random.default_rng(seed)
    masks = rng.random((n_resamples - 1, n)) < 0.5
    return np.vstack([np.zeros((1, n), dtype=bool), masks]), "monte carlo"


def paired_permutation_test(num_a, den_a, num_b, den_b, *, n_resamples: int = 20000, seed: int = 0,
                            confidence: float = 0.95, alternative: str = "two-sided", power: float = 0.8,
                            exact_max_units: int = EXACT_MAX_UNITS, interval: bool = True) -> PermutationResult:
    """Paired unit-swap permutation test of ``sum(num_b)/sum(den_b) - sum(num_a)/sum(den_a)``.

    A unit is a scene (clutter SR: successes / attempts; SCR: objects removed / placed), a pile
    of AP frames (``den`` = 1: the difference of mean pile AP), or a trial. Under H0 the two runs
    are exchangeable within each unit, so each unit's (A, B) pair is swapped or not with
    probability 1/2; the one-sided p-value is the mid-p share of swap patterns whose statistic is
    beyond the observed one (ties, the identity among them, at half weight: units whose two runs
    are alike make many ties, which the plain share counts in full and so rejects in fewer than
    alpha of null comparisons; ``benchmarks/bench_calibration.py``), the two-sided one twice the
    smaller tail (as :func:`mcnemar_midp`; identical runs give 1). Exact (all 2^n patterns) up to ``exact_max_units`` units, else
    Monte Carlo with ``n_resamples`` seeded patterns (the identity counted, so p > 0).
    The interval inverts the same test: the shifts ``delta`` for which "B - A = delta" (B's
    numerators less ``delta`` times its denominators) is not rejected at ``1 - confidence``; it
    excludes 0 exactly when the two-sided p is below ``1 - confidence`` (up to the bisection's
    1e-4; ``interval=False`` skips it: NaNs). Units with an empty denominator in either run are
    left out."""
    if alternative not in ("two-sided", "less", "greater"):
        raise ValueError(f"alternative must be 'two-sided', 'less' or 'greater', got {alternative!r}")
    _z(confidence)
    na, da, nb, db = _as_units(num_a, den_a, num_b, den_b)
    keep = (da > 0) & (db > 0)
    na, da, nb, db = na[keep], da[keep], nb[keep], db[keep]
    n = int(na.size)
    if n == 0:
        return PermutationResult(math.nan, 1.0, (math.nan, math.nan), "none", 0, 0.0, 0, math.nan,
                                 confidence, alternative)
    masks, method = _swap_patterns(n, n_resamples, seed, exact_max_units)
    m = masks.shape[0]
    # pooled denominators per pattern do not depend on the shift
    den_a_s = np.where(masks, db, da).sum(axis=1)
    den_b_s = np.where(masks, da, db).sum(axis=1)

    def stats_for(delta: float) -> np.ndarray:
        nb_d = nb - delta * db
        a_s = np.where(masks, nb_d, na).sum(axis=1) / den_a_s
        b_s = np.where(masks, na, nb_d).sum(axis=1) / den_b_s
        return b_s - a_s

    def p_for(delta: float, alt: str = alternative) -> float:
        t = stats_for(delta)
        obs, tol = t[0], 1e-12        # pattern 0 is the identity (no unit swapped), exact or not
        tied = np.count_nonzero(np.abs(t - obs) <= tol)   # the identity among them
        upper = (np.count_nonzero(t > obs + tol) + 0.5 * tied) / m
        lower = (np.count_nonzero(t < obs - tol) + 0.5 * tied) / m
        if alt == "two-sided":   # doubled mid-p tail, as the mid-p McNemar test: identical runs give 1
            return float(min(1.0, 2.0 * min(upper, lower)))
        return float(min(1.0, lower if alt == "less" else upper))

    diff = float(nb.sum() / db.sum() - na.sum() / da.sum())
    p = p_for(0.0)
    alpha = round(1.0 - confidence, 12)   # 1 - 0.95 is 0.05000000000000004 in floating point

    def edge(direction: float) -> float:
        inside, outside = diff, diff + direction * 2.0   # a ratio difference lies in [-1, 1] for rates
        if p_for(outside, "two-sided") >= alpha:     # accepted: p >= alpha (rejected: p < alpha)
            return outside
        for _ in range(40):
            mid = 0.5 * (inside + outside)
            if p_for(mid, "two-sided") >= alpha:
                inside = mid
            else:
                outside = mid
            if abs(outside - inside) < 1e-4:
                break
        return inside

    ci = (edge(-1.0), edge(1.0)) if interval else (math.nan, math.nan)
    if interval:
        ci = _consistent_with_zero(ci, diff, p_for(0.0, "two-sided") >= alpha)
    sd = float(np.std(stats_for(0.0)))
    resolvable = (_NORMAL.inv_cdf(1.0 - alpha / 2.0) + _NORMAL.inv_cdf(power)) * sd
    se = math.sqrt(p * (1.0 - p) / m) if method == "monte carlo" else 0.0
    return PermutationResult(diff, p, ci, method, m, se, n, resolvable, confidence, alternative)


def _consistent_with_zero(ci: tuple[float, float], diff: float, zero_accepted: bool) -> tuple[float, float]:
    """Make the interval hold 0 exactly when the test does not reject 0. Ties (units whose two
    runs are alike) make the p-value jump at a shift of exactly 0, so a bisection can stop a
    hair's breadth on the wrong side of it: 0 accepted but the edge found just above it (or the
    reverse); the edge is moved to 0 (or just past it)."""
    lo, hi = ci
    if zero_accepted and not lo <= 0.0 <= hi:
        return (0.0, hi) if lo > 0.0 else (lo, 0.0)
    if not zero_accepted and lo <= 0.0 <= hi:
        tiny = math.nextafter(0.0, diff if diff != 0.0 else 1.0)
        return (tiny, hi) if diff > 0.0 else (lo, tiny)
    return ci


def cluster_means(values, clusters) -> tuple[list, np.ndarray]:
    """``(cluster ids in first-seen order, mean of values per cluster)``: e.g. the mean AP of the
    views of each pile, the unit of :func:`paired_permutation_test` for AP (views of one pile
    are not independent)."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    clusters = list(clusters)
    if len(clusters) != values.size:
        raise ValueError(f"need one cluster id per value, got {len(clusters)} ids and {values.size} values")
    ids = list(dict.fromkeys(clusters))
    where = {c: i for i, c in enumerate(ids)}
    idx = np.array([where[c] for c in clusters], dtype=np.int64)
    sums = np.bincount(idx, weights=values, minlength=len(ids))
    counts = np.bincount(idx, minlength=len(ids))
    return ids, sums / counts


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

"""Text formatting shared by the run comparison (:mod:`~sbgrasp.trials.compare`) and the
reports (:mod:`~sbgrasp.trials.report`): percentages, paired differences, p-values, labels."""

from __future__ import annotations

import json

#: the paired tests of a comparison, as named in tables
TEST_LABELS = {"sr": "SR (pooled)", "first_attempt_sr": "SR first attempt", "scr": "SCR"}


def pct(x, unit: str = " %") -> str:
    """A rate in [0, 1] as a percentage with one decimal (``"-"`` for None)."""
    return "-" if x is None else f"{100 * x:.1f}{unit}"


def interval(ci) -> str:
    """A 95 % interval of a rate as `` [a, b]`` in percent (empty when there is none)."""
    return "" if not ci or ci[0] is None else f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def diff_ci(diff, ci) -> str:
    """A difference of rates in percentage points with its interval: ``+3.1 pp [-2.0, +8.4]``."""
    if diff is None:
        return "-"
    s = f"{100 * diff:+.1f} pp"
    if ci and ci[0] is not None and ci[1] is not None:
        s += f" [{100 * ci[0]:+.1f}, {100 * ci[1]:+.1f}]"
    return s


def p_value(p) -> str:
    """A p-value with four decimals, ``<=0.0001`` below that (``"-"`` for None)."""
    if p is None:
        return "-"
    return f"{p:.4f}" if p > 1e-4 else "<=0.0001"


def short(v, n: int = 60) -> str:
    """``v`` (a string, or anything as JSON) cut to ``n`` characters with ``...``."""
    s = v if isinstance(v, str) else json.dumps(v, default=str)
    return s if len(s) <= n else s[: n - 3] + "..."

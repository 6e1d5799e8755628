"""Calibration of every paired test sbgrasp ships: the rejection rate under the null, and the power.

Each test is run on ``--sims`` (default 2,000) simulated comparisons of two runs of one
detector (A and B drawn from the same process, paired by unit), at alpha 0.05; a calibrated
test rejects in 4-6 % of them (the Monte Carlo error of the rate itself is about 0.5 points at
2,000 comparisons). Then the power at the effect sizes the results tables claim or can resolve.

The simulated runs look like ours (shapes of the committed test runs, not their values):
- isolated: 240 paired trials (``isolated_test``), each trial its own success probability,
  most near 1 and a hard tail (93 % on average), one attempt each;
- clutter: 40 scenes (``clutter_test``), each scene its own success probability
  (0.15-0.85) and 5-8 attempts per run; SCR: 5-6 objects placed, each removed with the scene's
  probability;
- AP: 24 piles (``ap_test``: 8 per split) x 4 views, a pile level of 2-30 AP and view noise
  of 4 AP points, the pile's views correlated.

Tests: mid-p McNemar (two-sided: ``compare``, tables; one-sided: ``bench check``), the paired
unit-swap permutation test over scenes (SR, SCR) and over piles (AP), two- and one-sided,
Monte Carlo with ``--patterns`` swap patterns, mid-p; and, for reference, the exact conditional
McNemar test the project used before (conservative at these discordant counts).

Run: python benchmarks/bench_calibration.py [--sims 2000] [--patterns 2000] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sbgrasp.trials.stats import (  # noqa: E402
    mcnemar_exact,
    mcnemar_midp,
    mcnemar_midp_one_sided,
    paired_permutation_test,
)

ALPHA = 0.05
GOAL = (0.04, 0.06)


def isolated_pair(rng, n=240, delta=0.0):
    """Per-trial success probabilities (a mean of 0.93: 85 % easy trials, a hard tail), A and B
    independent given the trial; A's probabilities lowered by ``delta`` (B better by about
    ``delta``; lowering keeps the shift whole where a rate is near 1)."""
    hard = rng.random(n) < 0.15
    p = np.where(hard, rng.uniform(0.3, 0.9, n), rng.uniform(0.97, 1.0, n))
    a = rng.random(n) < np.clip(p - delta, 0.0, 1.0)
    b = rng.random(n) < p
    return a, b


def clutter_pair(rng, n=40, delta=0.0):
    p = rng.uniform(0.15, 0.85, n)
    da, db = rng.integers(5, 9, n), rng.integers(5, 9, n)
    sa, sb = rng.binomial(da, p), rng.binomial(db, np.clip(p + delta, 0.0, 1.0))
    placed = rng.integers(5, 7, n)
    q = rng.uniform(0.3, 1.0, n)
    ra, rb = rng.binomial(placed, q), rng.binomial(placed, np.clip(q + delta, 0.0, 1.0))
    return (sa, da, sb, db), (ra, placed, rb, placed)


def ap_pair(rng, piles=24, views=4, delta=0.0):
    level = rng.uniform(2.0, 30.0, piles)
    view = rng.normal(0.0, 3.0, (piles, views))          # shared by A and B: the same frames
    a = np.clip(level[:, None] + view + rng.normal(0.0, 4.0, (piles, views)), 0.0, None)
    b = np.clip(level[:, None] + view + delta + rng.normal(0.0, 4.0, (piles, views)), 0.0, None)
    return a.mean(axis=1), b.mean(axis=1)


def _mcnemar(a, b, how):
    lost = int(np.sum(a & ~b))
    gained = int(np.sum(b & ~a))
    return {"midp": mcnemar_midp, "exact": mcnemar_exact, "one-sided": mcnemar_midp_one_sided}[how](lost, gained)


def _perm(args, alternative, patterns, seed):
    na, da, nb, db = args
    return paired_permutation_test(na, da, nb, db, n_resamples=patterns, seed=seed, alternative=alternative,
                                   interval=False).p


def tests(patterns: int):
    """name -> (simulate(rng, delta) -> p). One-sided tests look for B worse (the regression check)."""
    ones = lambda x: np.ones_like(x)  # noqa: E731
    return {
        "McNemar mid-p, isolated SR (two-sided)": lambda rng, d, s: _mcnemar(*isolated_pair(rng, delta=d), "midp"),
        "McNemar mid-p, isolated SR (one-sided, bench check)":
            lambda rng, d, s: _mcnemar(*isolated_pair(rng, delta=d)[::-1], "one-sided"),
        "permutation over scenes, clutter SR (two-sided)":
            lambda rng, d, s: _perm(clutter_pair(rng, delta=d)[0], "two-sided", patterns, s),
        "permutation over scenes, clutter SCR (two-sided)":
            lambda rng, d, s: _perm(clutter_pair(rng, delta=d)[1], "two-sided", patterns, s),
        "permutation over scenes, clutter SR (one-sided, bench check)":
            lambda rng, d, s: _perm(clutter_pair(rng, delta=-d)[0], "less", patterns, s),
        "permutation over piles, AP (two-sided)":
            lambda rng, d, s: _perm((lambda a, b: (a, ones(a), b, ones(b)))(*ap_pair(rng, delta=d)),
                                    "two-sided", patterns, s),
        "permutation over piles, AP (one-sided, bench check)":
            lambda rng, d, s: _perm((lambda a, b: (a, ones(a), b, ones(b)))(*ap_pair(rng, delta=-d)),
                                    "less", patterns, s),
    }


#: printed for reference, not shipped as the primary test: the exact conditional McNemar test
REFERENCE = {"McNemar exact, isolated SR (two-sided; reference, not shipped)":
             lambda rng, d, s: _mcnemar(*isolated_pair(rng, delta=d), "exact")}


#: effect sizes at which the power is printed: what the tables claim or can resolve
EFFECTS = {"isolated": (0.05, 0.08), "clutter": (0.10, 0.15), "ap": (1.0, 2.0)}


def _effects(name: str):
    return EFFECTS["isolated" if "isolated" in name else "ap" if "AP" in name else "clutter"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sims", type=int, default=2000, help="simulated comparisons per test and effect")
    ap.add_argument("--patterns", type=int, default=2000, help="swap patterns per permutation test")
    ap.add_argument("--power-sims", type=int, default=500, help="simulated comparisons per power figure")
    ap.add_argument("--seed", type=int, default=2027)
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    for i, (name, run) in enumerate({**tests(args.patterns), **REFERENCE}.items()):
        rng = np.random.default_rng([args.seed, i])
        ps = np.array([run(rng, 0.0, k) for k in range(args.sims)])
        rate = float(np.mean(ps < ALPHA))
        se = float(np.sqrt(rate * (1 - rate) / args.sims))
        power = {}
        for d in _effects(name):
            rng = np.random.default_rng([args.seed, i, int(round(d * 1000))])
            power[str(d)] = float(np.mean([run(rng, d, k) < ALPHA for k in range(args.power_sims)]))
        rows.append({"test": name, "null_rejection_rate": rate, "rate_se": se, "shipped": name not in REFERENCE,
                     "within_goal": GOAL[0] <= rate <= GOAL[1], "power": power})
        print(f"{name:62s} null rejection {100 * rate:5.2f} % (+- {100 * se:.2f})  "
              f"{'ok' if rows[-1]['within_goal'] else 'OUTSIDE 4-6 %'}  power "
              + ", ".join(f"{k}: {100 * v:.0f} %" for k, v in power.items()), flush=True)
    out = {"alpha": ALPHA, "goal": list(GOAL), "sims": args.sims, "patterns": args.patterns,
           "power_sims": args.power_sims, "seed": args.seed, "effects": EFFECTS, "tests": rows,
           "wall_s": round(time.perf_counter() - t0, 1),
           "command": "python benchmarks/bench_calibration.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    shipped = [r for r in rows if r["shipped"]]
    print(f"{sum(r['within_goal'] for r in shipped)} of {len(shipped)} shipped tests within {GOAL[0]:.2f}-{GOAL[1]:.2f} "
          f"({out['wall_s']} s)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

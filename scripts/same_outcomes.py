"""Do two runs of the same protocol and detector have the same attempts?

Compares attempts.jsonl of two run directories attempt by attempt: the outcome, the executed
grasp (17 floats, world frame) and the lifted object, keyed by (trial, attempt). Used to check
that a speed change alters no outcome (README, "Speed").

Run: python scripts/same_outcomes.py RUN_BEFORE RUN_AFTER [--tolerance 1e-9]
Exit status 0 when every attempt matches, 1 otherwise (the differences are printed).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def compare(before: str, after: str, tolerance: float = 1e-9) -> dict:
    """Counts of matching / differing attempts between two run directories, and the differences."""
    from sbgrasp.trials.results import load_run

    a, b = load_run(before, warn=False), load_run(after, warn=False)
    rows_a = {(r["trial"], r["attempt"]): r for r in a.attempts}
    rows_b = {(r["trial"], r["attempt"]): r for r in b.attempts}
    diffs = []
    same = 0
    for key in sorted(set(rows_a) | set(rows_b)):
        ra, rb = rows_a.get(key), rows_b.get(key)
        if ra is None or rb is None:
            diffs.append((key, "only in " + ("after" if ra is None else "before")))
            continue
        what = []
        if ra["outcome"] != rb["outcome"]:
            what.append(f"outcome {ra['outcome']} -> {rb['outcome']}")
        if ra.get("lifted_object") != rb.get("lifted_object"):
            what.append(f"lifted {ra.get('lifted_object')} -> {rb.get('lifted_object')}")
        ga, gb = ra.get("grasp"), rb.get("grasp")
        if (ga is None) != (gb is None) or (ga is not None and not np.allclose(ga, gb, rtol=0.0, atol=tolerance)):
            what.append("grasp differs")
        if what:
            diffs.append((key, "; ".join(what)))
        else:
            same += 1
    return {"attempts_before": len(rows_a), "attempts_after": len(rows_b), "same": same, "differences": diffs}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("before")
    ap.add_argument("after")
    ap.add_argument("--tolerance", type=float, default=1e-9, help="largest grasp difference counted as equal")
    args = ap.parse_args()
    res = compare(args.before, args.after, args.tolerance)
    print(f"{args.before}: {res['attempts_before']} attempts; {args.after}: {res['attempts_after']} attempts; "
          f"{res['same']} identical (outcome, grasp, lifted object), {len(res['differences'])} different")
    for (trial, attempt), what in res["differences"][:50]:
        print(f"  trial {trial} attempt {attempt}: {what}")
    return 0 if not res["differences"] else 1


if __name__ == "__main__":
    sys.exit(main())

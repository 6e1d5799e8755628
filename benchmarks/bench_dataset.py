"""Dataset-generation wall time: the ``tiny`` preset on the primitive library and on the shipped library.

    python benchmarks/bench_dataset.py [--only primitives|shipped] [--repeat 1] [--json OUT]

Each run starts from an empty temporary folder (no label cache), so it measures a cold
generation: ``build_tiny_dataset`` (what the tests' ``tiny`` fixture builds) and
``sbgrasp data generate --config tiny`` on the committed object library (what
``tests/test_dataset.py::test_cli_tiny_on_the_shipped_library`` runs). It prints the
seconds of each run next to the budgets the tests used to assert (120 s and 60 s on
the 2-core reference machine) and whether each run fits them. Asserts nothing: wall
time depends on the machine and its load, so it belongs here, not in the tests.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

BUDGETS_S = {"primitives": 120.0, "shipped": 60.0}


def _primitives(tmp: Path) -> float:
    from sbgrasp.data.primitives import build_tiny_dataset

    t0 = time.perf_counter()
    build_tiny_dataset(tmp / "tiny")
    return time.perf_counter() - t0


def _shipped(tmp: Path) -> float:
    from sbgrasp.cli import main

    os.environ["SBGRASP_CACHE"] = str(tmp / "cache")  # cold label cache
    t0 = time.perf_counter()
    rc = main(["data", "generate", "--config", "tiny", "--out", str(tmp / "tiny"), "--no-progress"])
    dt = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"sbgrasp data generate exited with {rc}")
    return dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=tuple(BUDGETS_S), default=None)
    ap.add_argument("--repeat", type=int, default=1, help="cold runs of each case (default 1)")
    ap.add_argument("--json", default=None, metavar="OUT", help="also write the figures as JSON")
    a = ap.parse_args(argv)
    cases = {"primitives": _primitives, "shipped": _shipped}
    if a.only:
        cases = {a.only: cases[a.only]}
    res = {}
    for name, fn in cases.items():
        runs = []
        for _ in range(max(1, a.repeat)):
            with tempfile.TemporaryDirectory(prefix=f"bench_dataset_{name}_") as d:
                runs.append(fn(Path(d)))
        budget = BUDGETS_S[name]
        best = min(runs)
        res[name] = {"seconds": [round(r, 2) for r in runs], "best_s": round(best, 2), "budget_s": budget,
                     "within_budget": best <= budget}
        print(f"tiny preset, {name:10s}: " + ", ".join(f"{r:.1f}" for r in runs)
              + f" s (best {best:.1f} s; budget {budget:.0f} s: {'ok' if best <= budget else 'OVER'})", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps({"cpu_count": os.cpu_count(), "results": res}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

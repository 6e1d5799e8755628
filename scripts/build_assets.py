#!/usr/bin/env python
"""Rebuild the shipped object library (sim_assets/objects) from the procedural families.

    python scripts/build_assets.py                 # everything (deterministic, ~minutes on one core)
    python scripts/build_assets.py --only mug 'fork*' --jobs 2

Same as `sbgrasp assets build`; prints the time per object and the total.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    from sbgrasp.assets.commands import run_build

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", metavar="NAME", help="object names or patterns; default: all")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default=None, help="output folder (default: sim_assets/objects)")
    return run_build(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env bash
# The cell's ceiling (README, "The cell's ceiling"): the privileged detectors on the large
# protocols (seed 2027, never used for tuning), and the grip measurement on the tuning scenes.
#
#   scripts/ceiling.sh [OUT] [WORKERS]      (defaults: runs/t3, 1)
#
# Everything resumes: re-running skips finished trials.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/t3}
W=${2:-1}
for det in physics-oracle oracle; do
  sbgrasp trials clutter --protocol benchmarks/protocols/clutter_30.json --detector "$det" \
    --out "$OUT/clutter_30/$det" --workers "$W" --resume
  sbgrasp trials isolated --protocol benchmarks/protocols/isolated_gss_108.json --detector "$det" \
    --out "$OUT/isolated_gss_108/$det" --workers "$W" --resume
done
python benchmarks/bench_clutter_grip.py --scenes 8 | tee "$OUT/bench_clutter_grip.txt"

#!/usr/bin/env bash
# The README's result tables for the shipped weights (scripts/train_shipped.sh).
#
#   scripts/results.sh [DATA] [OUT]      (defaults: runs/default, runs/results)
#
# Table 1 / 2 analogues: AP of every detector on DATA's test splits (seen / similar / novel;
# learned detectors emit one grasp per seed), pairs compared frame by frame (sign-flip test).
# Table 3 analogue: isolated SR over benchmarks/protocols/isolated_120.json (10 GSS objects x 12
# seeded placements, one attempt each) and clutter SR / SCR over clutter_20.json (20 piles of
# 5-6 GSS + GDS objects, at most 8 attempts), seed 2026, the same seeds for every detector, with
# paired comparisons (exact McNemar on isolated trials, paired bootstrap over clutter scenes).
# Everything resumes: re-running skips finished models and trials.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-runs/default}
OUT=${2:-runs/results}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
python scripts/ap_tables.py "$OUT/ap" --data "$DATA" \
  --model antipodal=antipodal --model baseline=baseline --model full=full --model full_obs=full+obs \
  --note "antipodal=classical, untrained" --note "baseline=shipped" --note "full=shipped" --note "full_obs=shipped" \
  --pair baseline,full --pair baseline,full_obs --pair full,full_obs --pair antipodal,baseline
python scripts/sim_table.py "$OUT/table3" --isolated isolated_120 --clutter clutter_20 --workers 2 \
  --detector oracle --detector antipodal --detector baseline --detector full --detector full_obs=full+obs \
  --pair baseline,full --pair baseline,full_obs --pair antipodal,baseline --pair antipodal,full_obs

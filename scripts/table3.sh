#!/usr/bin/env bash
# The README's Table 3 analogue on the large protocols: every detector on isolated_gss_108 (all 12
# GSS objects x 9 seeded placements) and clutter_30 (30 piles), seed 2027, never used for tuning.
#
#   scripts/table3.sh [OUT] [WORKERS]      (defaults: runs/t3, 2)
#
# Runs go to OUT/<protocol>/<detector>; everything resumes (re-running skips finished trials).
# The table itself: scripts/table3_runs.py, which only reads finished runs.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/t3}
W=${2:-2}
DETECTORS=(oracle antipodal baseline full full+obs physics-oracle)
for kind in isolated clutter; do
  proto=$([ "$kind" = isolated ] && echo isolated_gss_108 || echo clutter_30)
  for det in "${DETECTORS[@]}"; do
    sbgrasp trials "$kind" --protocol "benchmarks/protocols/$proto.json" --detector "$det" \
      --out "$OUT/$proto/$det" --workers "$W" --resume
  done
done
python scripts/table3_runs.py --isolated "$OUT/isolated_gss_108" --clutter "$OUT/clutter_30" \
  --detector physics-oracle --detector oracle --detector antipodal --detector baseline \
  --detector full --detector full+obs \
  --pair baseline,full --pair baseline,full+obs --pair full,full+obs \
  --pair antipodal,baseline --pair antipodal,full --pair antipodal,full+obs | tee "$OUT/table3.md"

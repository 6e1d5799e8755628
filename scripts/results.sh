#!/usr/bin/env bash
# The README's result tables, from the runs of scripts/train_shipped.sh.
#
#   scripts/results.sh [WORK_DIR] [OUT]      (defaults: runs/shipped, runs/results)
#
# Table 1 / 2 analogues: AP of every model on the shipped-cpu-test set (WORK_DIR/test_data);
# the ablation models (WORK_DIR/full_no*, trained with ABLATION_EPOCHS) are compared with the
# full model trained on the same short schedule (WORK_DIR/full_short).
# Table 3 analogue: isolated SR (10 GSS objects x 3 poses) and clutter SR / SCR (10 scenes) in the
# simulated cell, same seeds for every detector, paired comparison of full against baseline.
# Everything resumes: re-running skips finished models and trials.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-runs/shipped}
OUT=${2:-runs/results}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
models=(--model antipodal=antipodal --model baseline=baseline --model full=full --model full_fs=full+fs --model full_obs=full+obs
        --note "antipodal=classical, untrained" --note "baseline=shipped, 8 epochs" --note "full=shipped, 8 epochs" --note "full_fs=shipped, 8 epochs"
        --note "full_obs=shipped, 8 epochs")
for m in full_short full_noMsCG full_noSBL full_noNcM; do
  if [ -f "$WORK/$m/final.pt" ]; then
    ep=$(python -c "import json,sys; print(json.load(open(sys.argv[1]))['epochs'])" "$WORK/$m/final.json")
    models+=(--model "$m=full@$WORK/$m/final.pt" --note "$m=$ep epoch(s)")
  fi
done
pairs=(--pair baseline,full --pair baseline,full_obs --pair full,full_obs --pair antipodal,baseline)
for m in full_noMsCG full_noSBL full_noNcM; do
  [ -f "$WORK/$m/final.pt" ] && pairs+=(--pair "full_short,$m")
done
python scripts/ap_tables.py "$OUT/ap" --data "$WORK/test_data" "${models[@]}" "${pairs[@]}"
python scripts/sim_table.py "$OUT/table3" --detector oracle --detector antipodal --detector baseline \
  --detector full --detector full_obs=full+obs --pair baseline,full --pair baseline,full_obs --scenes 10 --workers 2

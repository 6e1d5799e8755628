#!/usr/bin/env bash
# Rebuild the dataset and the three shipped cpu-preset weights (sbgrasp/weights/*_cpu.pt + .json),
# and optionally the ablation models of the Table 1 analogue.
#
#   scripts/train_shipped.sh [WORK_DIR] [EPOCHS] [SEG_EPOCHS] [ABLATION_EPOCHS]
#       defaults: runs/shipped, 8, 6, 0 (0 = no ablation models)
#
# Dataset: the "shipped-cpu" configuration (sbgrasp/training/shipped_data.py; resumable), plus the
# separate "shipped-cpu-test" test set the AP tables use. Training: one torch thread per model,
# baseline and full side by side (one per core), each run resumable: re-running the script
# continues where it stopped. The committed weights: EPOCHS=8, SEG_EPOCHS=6; the ablation models
# of the README's Table 1 (and the full model they are compared with): ABLATION_EPOCHS=1.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-runs/shipped}
EPOCHS=${2:-8}
SEG_EPOCHS=${3:-6}
ABL_EPOCHS=${4:-0}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
mkdir -p "$WORK"
python -m sbgrasp.training.shipped_data "$WORK/data" --workers 2 --no-progress
python -m sbgrasp.training.shipped_data "$WORK/test_data" --test --workers 2 --no-progress
sbgrasp data histogram --data "$WORK/data" --no-progress
train() {  # train NAME EPOCHS ARGS...
  local name=$1 epochs=$2; shift 2
  sbgrasp train --preset cpu --data "$WORK/data" --out "$WORK/$name" --epochs "$epochs" --seed 0 \
    --resume --threads 1 --no-progress "$@"
}
train baseline "$EPOCHS" --model baseline > "$WORK/train_baseline.log" 2>&1 &
train full "$EPOCHS" --model full > "$WORK/train_full.log" 2>&1 &
wait
train seg "$SEG_EPOCHS" --model seg > "$WORK/train_seg.log" 2>&1
for m in seg baseline full; do
  python -m sbgrasp.training.export "$WORK/$m" "$m"
done
if [ "$ABL_EPOCHS" -gt 0 ]; then
  train full_noMsCG "$ABL_EPOCHS" --model full --no-mscg > "$WORK/train_full_noMsCG.log" 2>&1 &
  train full_noSBL "$ABL_EPOCHS" --model full --no-sbl > "$WORK/train_full_noSBL.log" 2>&1 &
  wait
  train full_noNcM "$ABL_EPOCHS" --model full --no-ncm > "$WORK/train_full_noNcM.log" 2>&1 &
  train full_short "$ABL_EPOCHS" --model full > "$WORK/train_full_short.log" 2>&1 &
  wait
fi

#!/usr/bin/env bash
# Rebuild the dataset and the three shipped cpu-preset weights (sbgrasp/weights/*_cpu.pt + .json).
#
#   scripts/train_shipped.sh [WORK_DIR] [EPOCHS]     (defaults: runs/shipped, 2)
#
# Dataset: the reduced "shipped-cpu" configuration (sbgrasp/training/shipped_data.py; resumable).
# Training: one torch thread, niced, each run resumable (re-running the script continues
# where it stopped). EPOCHS=2 is the short schedule the committed weights were trained with.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-runs/shipped}
EPOCHS=${2:-2}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
mkdir -p "$WORK"
nice -n 10 python -m sbgrasp.training.shipped_data "$WORK/data" --workers 1 --no-progress
nice -n 10 sbgrasp data histogram --data "$WORK/data" --no-progress
for m in seg baseline full; do
  nice -n 10 sbgrasp train --model "$m" --preset cpu --data "$WORK/data" --out "$WORK/$m" \
    --epochs "$EPOCHS" --seed 0 --resume --no-progress
  python -m sbgrasp.training.export "$WORK/$m" "$m"
done

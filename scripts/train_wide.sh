#!/usr/bin/env bash
# Fine-tune the shipped baseline / full weights on the widened training set (issue 28).
#
#   scripts/train_wide.sh [OUT_DIR] [EPOCHS] [SEED]
#       defaults: runs/train_wide2, 2, 3  (the "wide, 2 epochs" rows of docs/results/shapes_dev)
#
# Builds the training shapes (pybullet_data random objects and perturbed copies of the seen
# objects, about 2 minutes), the `wide` dataset into runs/wide (432 objects labelled, then 130
# scenes: 9 minutes on 2 cores; resumable), and fine-tunes both models from the shipped
# weights at lr 3e-4, one OneCycle schedule over all EPOCHS, one torch thread per model, side by
# side (one per core). Every run is resumable: re-running the script continues where it stopped.
# The results are OUT_DIR/{baseline,full}/final.pt, used as `full@OUT_DIR/full/final.pt`; nothing
# is exported over the shipped weights.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/train_wide2}
EPOCHS=${2:-2}
SEED=${3:-3}
DATA=runs/wide
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
mkdir -p "$OUT"
sbgrasp assets build-shapes --split shapes_train --limit 300
sbgrasp data generate --config wide --out "$DATA" --workers 2 --no-progress
finetune() {  # finetune MODEL
  sbgrasp train --model "$1" --preset cpu --data "$DATA" --out "$OUT/$1" --epochs "$EPOCHS" --lr 3e-4 \
    --seed "$SEED" --init "sbgrasp/weights/$1_cpu.pt" --resume --threads 1 --keep-epochs --no-progress
}
finetune baseline > "$OUT/train_baseline.log" 2>&1 &
finetune full > "$OUT/train_full.log" 2>&1 &
wait
sha256sum "$OUT"/baseline/final.pt "$OUT"/full/final.pt | cut -c1-16

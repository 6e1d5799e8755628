#!/usr/bin/env bash
# Rebuild the datasets and the shipped cpu-preset weights (sbgrasp/weights/*_cpu.pt + .json).
#
#   scripts/train_shipped.sh [WORK_DIR] [EPOCHS] [SEG_EPOCHS] [FT_EPOCHS]
#       defaults: runs/train, 10, 0 (0 = keep the shipped segmentation net), 2
#
# Two stages (README "Shipped weights"): EPOCHS on the default set (below), then FT_EPOCHS on the
# large set (runs/large, 1,280 frames, about 11 minutes to generate on 2 cores) from those weights
# at lr 3e-4, seed 1 (WORK_DIR/ft_large/<model>); the second stage is what gets exported, its .json
# keeping the first stage's record under "init_from". FT_EPOCHS=0 exports the first stage.
#
# Dataset: the "default" preset (the whole object library: 34 seen objects in 40 training scenes
# x 8 views; 8 test scenes x 4 views per split), generated into runs/default (resumable; about
# 8 minutes on 2 cores). Training: one torch thread per model, baseline and full side by side
# (one per core), every epoch's model kept (epoch_NNN.pt, for scripts/val_curve.py), each run
# resumable: re-running the script continues where it stopped. The committed baseline / full
# weights: EPOCHS=10 on runs/default, then FT_EPOCHS=2 on runs/large. The committed seg_cpu.pt was trained earlier (6 epochs on
# the smaller shipped-cpu set, sbgrasp/weights/seg_cpu.json); SEG_EPOCHS > 0 retrains it here.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-runs/train}
EPOCHS=${2:-10}
SEG_EPOCHS=${3:-0}
FT_EPOCHS=${4:-2}
DATA=runs/default
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
mkdir -p "$WORK"
sbgrasp data generate --config default --out "$DATA" --workers 2 --no-progress
sbgrasp data histogram --data "$DATA" --no-progress
train() {  # train NAME EPOCHS ARGS...
  local name=$1 epochs=$2; shift 2
  sbgrasp train --preset cpu --data "$DATA" --out "$WORK/$name" --epochs "$epochs" --seed 0 \
    --resume --threads 1 --keep-epochs --no-progress "$@"
}
train baseline "$EPOCHS" --model baseline > "$WORK/train_baseline.log" 2>&1 &
train full "$EPOCHS" --model full > "$WORK/train_full.log" 2>&1 &
wait
if [ "$FT_EPOCHS" -gt 0 ]; then
  sbgrasp data generate --config large --out runs/large --workers 2 --no-progress
  finetune() {  # finetune NAME
    sbgrasp train --model "$1" --preset cpu --data runs/large --out "$WORK/ft_large/$1" --epochs "$FT_EPOCHS" \
      --lr 3e-4 --seed 1 --init "$WORK/$1/final.pt" --resume --threads 1 --keep-epochs --no-progress
  }
  finetune baseline > "$WORK/finetune_baseline.log" 2>&1 &
  finetune full > "$WORK/finetune_full.log" 2>&1 &
  wait
  for m in baseline full; do
    python -m sbgrasp.training.export "$WORK/ft_large/$m" "$m"
  done
else
  for m in baseline full; do
    python -m sbgrasp.training.export "$WORK/$m" "$m"
  done
fi
if [ "$SEG_EPOCHS" -gt 0 ]; then
  train seg "$SEG_EPOCHS" --model seg > "$WORK/train_seg.log" 2>&1
  python -m sbgrasp.training.export "$WORK/seg" seg
fi

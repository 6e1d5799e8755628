#!/usr/bin/env bash
# Train the shipped models on a GPU machine and bring the weights back: run this from the repository
# root there (e.g. through the workplace's device tool, whose $OUT folder comes back).
#
#   scripts/train_gpu.sh [OUT] [EPOCHS] [SEG_EPOCHS] [PRESET]
#       defaults: $OUT (or runs/gpu_out), 18, 6, large
#
# Installs the project (scripts/setup.sh: CPU torch unless a CUDA torch is already installed there),
# generates the dataset preset, trains baseline and full one after the other on cuda (DataLoader
# workers build the samples), then the seg net, keeps every epoch, and copies final.pt / final.json,
# the loss logs and the exported weights (OUT/weights/*_cpu.pt, the cpu preset's architecture) to OUT.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-${OUT:-runs/gpu_out}}
EPOCHS=${2:-18}
SEG_EPOCHS=${3:-6}
PRESET=${4:-large}
WORK=runs/gpu_train
DATA=runs/$PRESET
python3 -c "import torch" 2>/dev/null || bash scripts/setup.sh
python3 -c "import sbgrasp" 2>/dev/null || python3 -m pip install -q -e .
python3 -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name(0))"
W=$(( $(nproc) > 4 ? 4 : $(nproc) ))
sbgrasp data generate --config "$PRESET" --out "$DATA" --workers "$(nproc)" --no-progress
sbgrasp data histogram --data "$DATA" --no-progress
for m in baseline full; do
  sbgrasp train --model "$m" --preset cpu --data "$DATA" --out "$WORK/$m" --epochs "$EPOCHS" --seed 0 --resume \
    --device cuda --workers "$W" --threads 2 --keep-epochs --no-progress
done
if [ "$SEG_EPOCHS" -gt 0 ]; then
  sbgrasp train --model seg --preset cpu --data "$DATA" --out "$WORK/seg" --epochs "$SEG_EPOCHS" --seed 0 --resume \
    --device cuda --workers "$W" --threads 2 --no-progress
fi
mkdir -p "$OUT/weights"
for m in baseline full seg; do
  [ -f "$WORK/$m/final.pt" ] || continue
  mkdir -p "$OUT/$m"
  cp "$WORK/$m/final.pt" "$WORK/$m/final.json" "$WORK/$m/losses.jsonl" "$OUT/$m/"
  python3 -c "from sbgrasp.training.export import export; export('$WORK/$m', '$m', '$OUT/weights')"
done
echo "weights in $OUT/weights; copy them to sbgrasp/weights/ to ship them"

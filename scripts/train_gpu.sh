#!/usr/bin/env bash
# Trains the `paper` preset (NeRF's two 8 x 256 MLPs, 64 + 128 samples per ray, 1024 rays
# a step) on one shared sequence on one GPU, within 10 minutes of an H100 (issue 12,
# item 5):
#   1. mining on the CPU (`nerfels mine`, cached: a second run reuses the mined set), timed
#      apart, since it is not GPU work and a rerun skips it;
#   2. `nerfels train --preset paper --device cuda --minutes 9` on that mined set, then the
#      reports on the same GPU (final validation on 512 held-out crops, cross-view PSNR,
#      strips, t-SNE, footprint): model.pt, model.json, model.*.png beside OUT.
# Usage: bash scripts/train_gpu.sh [DATASET] [OUT] [MINUTES] [DEVICE]
#   defaults: ../shared/data/hololens-000  runs/gpu/<dataset name>/model.pt  9  cuda
#   MINE_ARGS="--paper" mines with the paper's settings (80 px crops, every observation)
#   instead of the CPU default the committed models use; THREADS (default 8) CPU threads
#   for the CPU side (ray draws, planar warps, splats, t-SNE).
# A device this torch cannot use stops it before the mining, with one line.
set -euo pipefail
DATA=${1:-../shared/data/hololens-000}
OUT=${2:-runs/gpu/$(basename "$DATA")/model.pt}
MINUTES=${3:-9}
DEVICE=${4:-cuda}
NERFELS=${NERFELS:-.venv/bin/nerfels}
PY=${PY:-.venv/bin/python}
THREADS=${THREADS:-8}
MINE_ARGS=${MINE_ARGS:-}
MINED=${OUT%.pt}.mined

# The one device check of the commands (nerfels.render.device), before any work.
"$PY" - "$DEVICE" <<'PYEOF'
import sys

import torch

from nerfels.errors import ConfigError
from nerfels.render.device import check_device

try:
    dev = check_device(sys.argv[1], "--device")
except ConfigError as exc:
    sys.exit(f"train_gpu.sh: error: {exc}")
name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else dev.type
print(f"device {dev}: {name}; torch {torch.__version__}")
PYEOF
mkdir -p "$(dirname "$OUT")"

t0=$(date +%s)
# shellcheck disable=SC2086  # MINE_ARGS is a list of flags
"$NERFELS" mine "$DATA" --out "$MINED" --quiet $MINE_ARGS
t1=$(date +%s)
"$NERFELS" train "$DATA" --overwrite --out "$OUT" --mined "$MINED.npz" --preset paper --device "$DEVICE" --minutes "$MINUTES" \
  --threads "$THREADS" --quiet
t2=$(date +%s)

echo "mining $((t1 - t0)) s (CPU); training + reports $((t2 - t1)) s on $DEVICE (budget 600 s) -> $OUT"
if [ $((t2 - t1)) -gt 600 ]; then
  echo "train_gpu.sh: warning: over the 10-minute budget; lower MINUTES" >&2
fi

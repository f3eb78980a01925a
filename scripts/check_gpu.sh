#!/usr/bin/env bash
# The GPU checks of issue 12 item 5, for a machine with CUDA (a few minutes plus mining):
#   1. the CUDA tests, which skip without CUDA (here none may skip: -rs lists skips);
#   2. one minute of the `paper` preset on DATASET through scripts/train_gpu.sh, whose
#      steps per second and report seconds say what the 9-minute run of the script gives.
# Usage: bash scripts/check_gpu.sh [DATASET] [MINUTES]   (default ../shared/data/hololens-000, 1)
set -euo pipefail
DATA=${1:-../shared/data/hololens-000}
MINUTES=${2:-1}
PY=${PY:-.venv/bin/python}
OUT=${OUT:-runs/gpu-check/$(basename "$DATA")/model.pt}

"$PY" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 'check_gpu.sh: error: no CUDA in this torch')"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
"$PY" -m pytest -q -rs -p no:cacheprovider tests/render/test_device.py tests/train/test_device.py tests/cli/test_device.py
bash scripts/train_gpu.sh "$DATA" "$OUT" "$MINUTES" cuda
"$PY" - "${OUT%.pt}.json" <<'PYEOF'
import json
import sys

r = json.load(open(sys.argv[1]))
cv = r.get("cross_view_psnr", {})
print(f"paper preset: {r['iters']} steps in {r['seconds']:.0f} s ({r['iters'] / max(r['seconds'], 1e-9):.2f} steps/s), "
      f"val PSNR {r['val_psnr']:.2f} dB, planar {r['planar']['psnr_masked']:.2f} dB; cross-view {cv.get('seconds')} s: "
      f"n {cv.get('n')}, nerfel {cv.get('nerfel')}, planar {cv.get('planar')}")
PYEOF

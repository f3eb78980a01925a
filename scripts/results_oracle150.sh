#!/usr/bin/env bash
# docs/results.md §3.68: the oracle (`simulated`) with 24 patches and brightness + Student-t (§3.63's
# `bp`) on holo-150's 102 PnP solves, photometric only from the truth, against its `b0` twin:
# does §3.63's holo-22 oracle figure (0.76x / 1.07x PnP) hold on 102 pairs?
#   bash scripts/results_oracle150.sh          # the two runs, then the comparison
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/o150}
B=/work/runs9/base
D=(../shared/data/hololens-000 --pairs /work/runs9/pairs/holo-150-ok.csv --features sift
   --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress --method simulated
   --option n_select=24 --option preset=noise --option reprojection=false --start gt)
ev "$OUT/sim24-bp-gt" "${D[@]}" --option brightness=patch --option robust_photo=student-t
ev "$OUT/sim24-b0-gt" "${D[@]}"
PYTHONPATH=$PWD "$PY" -m nerfels.cli compare "$OUT/sim24-bp-gt" "$OUT/sim24-b0-gt" --baseline $B/H150-pnp \
  --line 0.75 --out "$OUT/cmp-pnp"
PYTHONPATH=$PWD "$PY" -m nerfels.cli compare "$OUT/sim24-bp-gt" --baseline "$OUT/sim24-b0-gt" --out "$OUT/cmp-b0"

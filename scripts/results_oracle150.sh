#!/usr/bin/env bash
# docs/results.md §3.68: the oracle (`simulated`) with 24 patches and brightness + Student-t (§3.63's
# `bp`) on holo-150's 102 PnP solves, photometric only from the truth, against its `b0` twin:
# does §3.63's holo-22 oracle figure (0.76x / 1.07x PnP) hold on 102 pairs?
#   bash scripts/results_oracle150.sh          # the two runs, then the comparison
#   PARTS=def bash scripts/results_oracle150.sh   # the same two in the defaults (the joint `fast` LM from PnP)
#   PARTS=pnp bash scripts/results_oracle150.sh   # bp photometric only, started at PnP
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/o150}
B=/work/runs9/base
D=(../shared/data/hololens-000 --pairs /work/runs9/pairs/holo-150-ok.csv --features sift
   --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress --method simulated
   --option n_select=24)
BP=(--option brightness=patch --option robust_photo=student-t)
GT=(--option preset=noise --option reprojection=false --start gt)
cmp() { PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite "$@"; }
for part in ${PARTS:-gt}; do case $part in
gt)  ev "$OUT/sim24-bp-gt" "${D[@]}" "${GT[@]}" "${BP[@]}"
     ev "$OUT/sim24-b0-gt" "${D[@]}" "${GT[@]}"
     cmp "$OUT/sim24-bp-gt" "$OUT/sim24-b0-gt" --baseline $B/H150-pnp --line 0.75 --out "$OUT/cmp-pnp"
     cmp "$OUT/sim24-bp-gt" --baseline "$OUT/sim24-b0-gt" --out "$OUT/cmp-b0" ;;
def) ev "$OUT/sim24-bp-def" "${D[@]}" "${BP[@]}"
     ev "$OUT/sim24-b0-def" "${D[@]}"
     cmp "$OUT/sim24-bp-def" "$OUT/sim24-b0-def" --baseline $B/H150-pnp --line 0.85 --out "$OUT/cmp-def" ;;
pnp) ev "$OUT/sim24-bp-pnp" "${D[@]}" --option preset=noise --option reprojection=false "${BP[@]}"
     cmp "$OUT/sim24-bp-pnp" --baseline $B/H150-pnp --line 0.75 --out "$OUT/cmp-bp-pnp" ;;
*) echo "unknown part $part" >&2; exit 2 ;;
esac; done

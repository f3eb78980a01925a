#!/usr/bin/env bash
# docs/results.md §3.62 (session 14, coordinator): the Nerfels placed for coverage (`strategy=coverage`,
# which is not capped by PnP's inliers per grid cell, so n_select=24 gives 24) on holo-22, photometric
# only from the truth and from PnP, and the defaults, beside §3.57's keypoint-placed runs
# (KP: the runs of scripts/results_nsel22.sh, default runs/n22) and PnP (/work/runs9/base/H-pnp).
# Usage: bash scripts/results_coverage14.sh        (from the repository root)
set -euo pipefail
source "$(dirname "$0")/runs.sh"
OUT=${OUT:-runs/cov14}; KP=${KP:-runs/n22}; PNP=${PNP:-/work/runs9/base/H-pnp}
H=(../shared/data/hololens-000 --pairs /work/runs9/pairs/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift
   --workers 1 --threads 1 --no-progress --method nerfels --model assets/models/hololens-000/model.pt
   --inversion-cache /work/cache/inv-hololens --option strategy=coverage)
PHOTO=(--option preset=noise --option reprojection=false)
ev "$OUT/c24-gt" "${H[@]}" "${PHOTO[@]}" --start gt --option n_select=24
ev "$OUT/c6-gt" "${H[@]}" "${PHOTO[@]}" --start gt
ev "$OUT/c24-def" "${H[@]}" --option n_select=24
ev "$OUT/c24-pnp" "${H[@]}" "${PHOTO[@]}" --option n_select=24
N=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)
"${N[@]}" "$OUT"/{c6-gt,c24-gt,c24-pnp,c24-def} --baseline "$PNP" --line 0.75 --out "$OUT/cmp-pnp" > /dev/null
"${N[@]}" "$OUT"/{c6-gt,c24-gt} --baseline "$KP/n6-gt" --out "$OUT/cmp-kp6" > /dev/null
"${N[@]}" "$OUT/c24-gt" --baseline "$KP/n24-gt" --out "$OUT/cmp-kp24" > /dev/null
"${N[@]}" "$OUT/c24-def" --baseline "$KP/n24-def" --out "$OUT/cmp-def" > /dev/null
for c in cmp-pnp cmp-kp6 cmp-kp24 cmp-def; do
  echo "== $c"; sed -n '/^| run |  | pairs/,$p' "$OUT/$c/table.md" | grep -E '^\| |Holm'
done
for r in c6-gt c24-gt c24-pnp c24-def; do echo "$r: $(cpu "$OUT/$r") CPU s over the 22 pairs"; done

#!/usr/bin/env bash
# docs/results.md §3.56: more Nerfels (n_select=12 / 24, the paper's 6 by default) on the clean demo
# room with SIFT, photometric only from the truth and from PnP, and the defaults with 12, beside
# §3.44's runs (/work/runs11-saved/roomdensity/rd/{bake-gt,bake-pnp,bdef-pnp}) and PnP
# (/work/runs10/room-clean-sift-pnp).  Usage: bash scripts/results_nselect.sh
set -euo pipefail
source "$(dirname "$0")/runs.sh"
OUT=${OUT:-runs/np}
mkdir -p "$OUT"
[ -d "$OUT/inv" ] || cp -r /work/cache/inv-demo-room-clean "$OUT/inv"
ROOM=(/work/runs9/demo-room --pairs /work/runs9/pairs/synth-20.csv --features sift --match-cache /work/cache/demo-room-sift
      --inversion-cache "$OUT/inv" --workers 1 --threads 1 --method nerfels --model assets/demo/model.pt --no-progress)
PHOTO=(--option preset=noise --option reprojection=false)
ev "$OUT/n12-gt"  "${ROOM[@]}" "${PHOTO[@]}" --start gt --option n_select=12
ev "$OUT/n24-gt"  "${ROOM[@]}" "${PHOTO[@]}" --start gt --option n_select=24
ev "$OUT/n12-pnp" "${ROOM[@]}" "${PHOTO[@]}" --option n_select=12
ev "$OUT/n24-pnp" "${ROOM[@]}" "${PHOTO[@]}" --option n_select=24
ev "$OUT/n12-def" "${ROOM[@]}" --option n_select=12
R=/work/runs11-saved/roomdensity/rd; P=/work/runs10/room-clean-sift-pnp
N=(env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite)
"${N[@]}" "$R/bake-gt" "$OUT/n12-gt" "$OUT/n24-gt" "$R/bake-pnp" "$OUT/n12-pnp" "$R/bdef-pnp" "$OUT/n12-def" \
  --baseline "$P" --out "$OUT/cmp-pnp" > /dev/null
"${N[@]}" "$OUT/n24-pnp" --baseline "$P" --out "$OUT/cmp-n24pnp" > /dev/null
"${N[@]}" "$OUT/n12-gt" "$OUT/n24-gt" --baseline "$R/bake-gt" --out "$OUT/cmp-gt" > /dev/null
"${N[@]}" "$OUT/n12-pnp" --baseline "$R/bake-pnp" --out "$OUT/cmp-frompnp" > /dev/null
"${N[@]}" "$OUT/n24-pnp" --baseline "$R/bake-pnp" --out "$OUT/cmp-n24frompnp" > /dev/null
"${N[@]}" "$OUT/n12-def" --baseline "$R/bdef-pnp" --out "$OUT/cmp-def" > /dev/null
for c in cmp-pnp cmp-n24pnp cmp-gt cmp-frompnp cmp-n24frompnp cmp-def; do
  echo "== $c"; sed -n '/^| run |  | pairs/,$p' "$OUT/$c/table.md" | grep -E '^\| |Holm'
done
for r in n12-gt n24-gt n12-pnp n24-pnp n12-def; do echo "$r: $(cpu "$OUT/$r") CPU s over the 20 pairs"; done

#!/usr/bin/env bash
# docs/results.md §3.44: the Nerfels' density on exact data. Photometric-only runs of `nerfels`
# (bake, renderer=baked-colour, renderer=mlp) on the clean demo room from the truth and from PnP.
# Usage: bash scripts/results_roomdensity.sh [VARIANT ...]   (default: every one, in order)
set -euo pipefail
ROOM=/work/runs9/demo-room
PAIRS=/work/runs9/pairs/synth-20.csv
OUT=${OUT:-runs/rd}
INV=$OUT/inv        # seeded by: cp -r /work/cache/inv-demo-room-clean runs/rd/inv
mkdir -p "$OUT"
[ -d "$INV" ] || cp -r /work/cache/inv-demo-room-clean "$INV"
common=(--pairs "$PAIRS" --features sift --match-cache /work/cache/demo-room-sift
        --inversion-cache "$INV" --workers 1 --threads 1)
photo=(--option preset=noise --option reprojection=false)
source "$(dirname "$0")/runs.sh"
run() { local name=$1; shift; ev "$OUT/$name" "$ROOM" "${common[@]}" "$@"; }  # name, then eval arguments
variants=${*:-"bake-gt bake-pnp bc-gt bc-pnp mlp-gt mlp-pnp d6-pnp bcdef-pnp d6-gt bdef-pnp"}
for v in $variants; do
  case $v in
    bake-gt)   run $v --method nerfels --model assets/demo/model.pt "${photo[@]}" --start gt ;;
    bake-pnp)  run $v --method nerfels --model assets/demo/model.pt "${photo[@]}" ;;
    bc-gt)     run $v --method nerfels --model assets/demo/model.pt "${photo[@]}" --option renderer=baked-colour --start gt ;;
    bc-pnp)    run $v --method nerfels --model assets/demo/model.pt "${photo[@]}" --option renderer=baked-colour ;;
    mlp-gt)    run $v --method nerfels --model assets/demo/model.pt "${photo[@]}" --option renderer=mlp --start gt ;;
    mlp-pnp)   run $v --method nerfels --model assets/demo/model.pt "${photo[@]}" --option renderer=mlp ;;
    d6-gt)     run $v --method direct --option reprojection=false --option direct_patches=6 --start gt ;;
    d6-pnp)    run $v --method direct --option reprojection=false --option direct_patches=6 ;;
    bcdef-pnp) run $v --method nerfels --model assets/demo/model.pt --option renderer=baked-colour ;;
    bdef-pnp)  run $v --method nerfels --model assets/demo/model.pt ;;
    *) echo "unknown variant $v" >&2; exit 2 ;;
  esac
done

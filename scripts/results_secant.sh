#!/usr/bin/env bash
# docs/results.md §3.46: a secant LM on the exact room. Photometric-only runs of `nerfels` on the
# clean demo room (SIFT) from the truth and from PnP, with `lm_fd_schedule` (secant LM stages, coarse
# to fine, before the solve) and optionally a secant final solve (`lm_jacobian=central-differences
# lm_fd_step=H`), beside §3.44's plain runs (/work/runs11-saved/roomdensity/rd/).
# Usage: bash scripts/results_secant.sh [VARIANT ...]   (default: the first five runs, in order)
#   e.g. bash scripts/results_secant.sh s842-gt s842-pnp bc-s4c1-gt bc-s4c1-pnp costs costs-bc
set -euo pipefail
ROOM=/work/runs9/demo-room
PAIRS=${PAIRS:-/work/runs9/pairs/synth-20.csv}
OUT=${OUT:-runs/sec}
INV=$OUT/inv        # seeded by: cp -r /work/cache/inv-demo-room-clean runs/sec/inv
mkdir -p "$OUT"
[ -d "$INV" ] || cp -r /work/cache/inv-demo-room-clean "$INV"
common=(--pairs "$PAIRS" --features sift --match-cache /work/cache/demo-room-sift
        --inversion-cache "$INV" --workers 1 --threads 1 --method nerfels --model assets/demo/model.pt)
photo=(--option preset=noise --option reprojection=false)
s41=(--option lm_fd_schedule=0.004,0.001)                     # secant stages, then the exact derivative
s4c1=(--option lm_fd_schedule=0.004 --option lm_jacobian=central-differences --option lm_fd_step=0.001)  # final solve secant too
s842=(--option lm_fd_schedule=0.008,0.004,0.002)               # coarser
s842c1=(--option lm_fd_schedule=0.008,0.004,0.002 --option lm_jacobian=central-differences --option lm_fd_step=0.001)
source "$(dirname "$0")/runs.sh"
run() { local name=$1; shift; ev "$OUT/$name" "$ROOM" "${common[@]}" "$@"; }  # name, then eval arguments
variants=${*:-"bake-gt s41-gt s41-pnp s4c1-gt s4c1-pnp"}
for v in $variants; do
  case $v in
    bake-gt)     run $v "${photo[@]}" --start gt ;;          # main's plain path: must reproduce rd/bake-gt
    s41-gt)      run $v "${photo[@]}" "${s41[@]}" --start gt ;;
    s41-pnp)     run $v "${photo[@]}" "${s41[@]}" ;;
    s4c1-gt)     run $v "${photo[@]}" "${s4c1[@]}" --start gt ;;
    s4c1-pnp)    run $v "${photo[@]}" "${s4c1[@]}" ;;
    s842-gt)     run $v "${photo[@]}" "${s842[@]}" --start gt ;;
    s842-pnp)    run $v "${photo[@]}" "${s842[@]}" ;;
    s842c1-gt)   run $v "${photo[@]}" "${s842c1[@]}" --start gt ;;
    s842c1-pnp)  run $v "${photo[@]}" "${s842c1[@]}" ;;
    bc-s41-gt)   run $v "${photo[@]}" "${s41[@]}" --option renderer=baked-colour --start gt ;;
    bc-s41-pnp)  run $v "${photo[@]}" "${s41[@]}" --option renderer=baked-colour ;;
    bc-s4c1-gt)  run $v "${photo[@]}" "${s4c1[@]}" --option renderer=baked-colour --start gt ;;
    bc-s4c1-pnp) run $v "${photo[@]}" "${s4c1[@]}" --option renderer=baked-colour ;;
    def-s41-pnp) run $v "${s41[@]}" ;;                          # the defaults (joint, from PnP)
    def-s4c1-pnp) run $v "${s4c1[@]}" ;;
    costs)       # §3.46 table 4: the bake's cost at the truth, PnP and every run's end, as it is and smoothed
      R=/work/runs11-saved/roomdensity/rd
      runs=(); for n in s41-gt s41-pnp s4c1-gt s4c1-pnp s842-gt s842-pnp; do runs+=(--run $n=$OUT/$n/results.json); done
      for n in bake-gt bake-pnp bc-gt bc-pnp; do runs+=(--run $n=$R/$n/results.json); done
      nice -n 10 env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" scripts/secant_costs.py "$ROOM" "$PAIRS" \
        $OUT/cost-bake.jsonl --match-cache /work/cache/demo-room-sift --inversion-cache "$INV" \
        --pnp /work/runs10/room-clean-sift-pnp/results.json "${runs[@]}" --smooth 0.001,0.004 > $OUT/cost-bake.md
      nice -n 10 env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" scripts/secant_costs.py "$ROOM" "$PAIRS" \
        $OUT/cost-spread.jsonl --match-cache /work/cache/demo-room-sift --inversion-cache "$INV" \
        --pnp /work/runs10/room-clean-sift-pnp/results.json --smooth 0.001,0.004 --stencil-spread 5 > $OUT/cost-spread.md ;;
    costs-bc)    # the same on the MLP density's cost (renderer=baked-colour), smoothed over 1 mm
      R=/work/runs11-saved/roomdensity/rd
      nice -n 10 env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD "$PY" scripts/secant_costs.py "$ROOM" "$PAIRS" \
        $OUT/cost-bc.jsonl --match-cache /work/cache/demo-room-sift --inversion-cache "$INV" \
        --pnp /work/runs10/room-clean-sift-pnp/results.json --option renderer=baked-colour \
        --run bc-gt=$R/bc-gt/results.json --run bc-pnp=$R/bc-pnp/results.json \
        --run bc-s4c1-gt=$OUT/bc-s4c1-gt/results.json --run bc-s4c1-pnp=$OUT/bc-s4c1-pnp/results.json \
        --smooth 0.001 --stencil-spread 3 > $OUT/cost-bc.md ;;
    *) echo "unknown variant $v" >&2; exit 2 ;;
  esac
done

#!/usr/bin/env bash
# docs/results.md §3.46: a secant LM on the exact room. Photometric-only runs of `nerfels` on the
# clean demo room (SIFT) from the truth and from PnP, with `lm_fd_schedule` (secant LM stages, coarse
# to fine, before the solve) and optionally a secant final solve (`lm_jacobian=central-differences
# lm_fd_step=H`), beside §3.44's plain runs (/work/runs11-saved/roomdensity/rd/).
# Usage: bash scripts/results_secant.sh [VARIANT ...]   (default: every one, in order)
set -euo pipefail
PY=${PY:-/work/main/.venv/bin/python}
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
run() {  # name, then eval arguments
  local name=$1; shift
  [ -f "$OUT/$name/results.json" ] && { echo "skip $name"; return; }
  echo "$(date -u +%T) $name"
  nice -n 10 /usr/bin/time -v -o "$OUT/$name.time" env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \
    PYTHONPATH=$PWD "$PY" -m nerfels.cli eval "$ROOM" "${common[@]}" "$@" --out "$OUT/$name" > "$OUT/$name.log" 2>&1
}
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
    *) echo "unknown variant $v" >&2; exit 2 ;;
  esac
done

#!/usr/bin/env bash
# docs/results.md §3.55 "Why the oracle drifts on exact data (session 13)": every run and table.
#   bash scripts/results_oraclegap.sh centres     # item 2: the pixel-centre convention on one exact pair
#   bash scripts/results_oraclegap.sh residuals   # item 1: simulated's per-patch residual at the truth
#   bash scripts/results_oraclegap.sh runs        # item 3: one cause at a time, 20 pairs from the truth
#   bash scripts/results_oraclegap.sh report      # the comparison tables of the runs
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-/work/main/.venv/bin/python}
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
OUT=${OUT:-runs/og}
mkdir -p "$OUT"
source scripts/runs.sh  # ev OUT ARGS (skipped when complete; nice, one thread, OUT.time), cpu OUT
P20=/work/runs9/pairs/synth-20.csv
ROOMD="/work/runs9/demo-room --features sift --match-cache /work/cache/demo-room-sift --workers 1 --threads 1"
PHOTO="--start gt --option preset=noise --option reprojection=false"
SIM="--pairs $P20 --method simulated $PHOTO"
PNP=/work/runs10/room-clean-sift-pnp
VARIANTS="plain maxpts r015 ps32 ps8 bright pf05 blur2 sel12 sel24"
opts() {  # the one option each variant changes
  case $1 in
    plain) ;;
    maxpts) echo "--option max_points=1048576" ;;   # every reference pixel of the sphere, no stride subsampling
    r015) echo "--option radius=0.15" ;;            # half the sphere: fewer depth edges / occluders inside a patch
    ps32) echo "--option patch_size=32" ;;          # 4x the query pixels over the same box
    ps8) echo "--option patch_size=8" ;;
    bright) echo "--option brightness=patch" ;;     # per-patch affine brightness (preset=noise has none)
    pf05) echo "--option query_prefilter=0.5" ;;    # the query anti-aliased per patch: a Gaussian of 0.5x its grid spacing
    blur2) echo "--option blur_sigmas=2" ;;        # both images blurred by 2 px (one level)
    sel12) echo "--option n_select=12" ;;          # twice the patches a pair (the same 8 x 6 grid)
    sel24) echo "--option n_select=24" ;;          # four times
  esac
}
for step in "$@"; do
  case $step in
    centres) for q in 4 6; do nice -n 10 $PY scripts/oraclegap.py centres /work/runs9/demo-room --ref 0 --query $q --rerender; done ;;
    residuals) nice -n 10 $PY scripts/oraclegap.py residuals /work/runs9/demo-room $P20 --max-pairs 4 \
                 --match-cache /work/cache/demo-room-sift --out "$OUT/residuals.json" ;;
    runs) for v in $VARIANTS; do ev "$OUT/sim-$v" $ROOMD $SIM $(opts $v); echo "$v $(cpu "$OUT/sim-$v") CPU s"; done ;;
    report) args=(); for v in $VARIANTS; do [ -f "$OUT/sim-$v/results.json" ] && args+=("$OUT/sim-$v"); done
            PYTHONPATH=$PWD $PY -m nerfels.cli compare --overwrite "${args[@]}" --baseline "$OUT/sim-plain" --out "$OUT/cmp-plain"
            PYTHONPATH=$PWD $PY -m nerfels.cli compare --overwrite "${args[@]}" --baseline $PNP --out "$OUT/cmp-pnp"
            [ -f "$OUT/sim-sel24/results.json" ] && PYTHONPATH=$PWD $PY -m nerfels.cli compare --overwrite "$OUT/sim-sel24" --baseline "$OUT/sim-sel12" --out "$OUT/cmp-sel"
            for v in $VARIANTS; do [ -f "$OUT/sim-$v.time" ] && echo "$v $(cpu "$OUT/sim-$v") CPU s (20 pairs)"; done ;;
    *) echo "unknown step $step" >&2; exit 2 ;;
  esac
done

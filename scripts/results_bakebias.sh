#!/usr/bin/env bash
# docs/results.md §3.42: which part of the bake loses the pose.  Step 1, the first-order
# shift at the truth of each renderer variant (scripts/render_fidelity.py --shift), the
# first 8 pairs of holo-22, shipped textured HoloLens model; one line a variant:
#   bash scripts/results_bakebias.sh shift   -> runs/bb/s-<name>.jsonl
#   python scripts/render_fidelity.py --report runs/bb/s-*.jsonl
set -euo pipefail
PY=${PYTHON:-/work/main/.venv/bin/python}
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
mkdir -p runs/bb
shift_run() {  # name, options...
  local name=$1; shift
  local opts=()
  for o in "$@"; do opts+=(--option "$o"); done
  rm -f runs/bb/s-$name.jsonl
  nice -n 10 $PY scripts/render_fidelity.py ../shared/data/hololens-000 /work/runs9/pairs/holo-22.csv \
    runs/bb/s-$name.jsonl --model assets/models/hololens-000/model.pt --max-pairs 8 --features sift \
    --match-cache /work/cache/hololens-000-sift --inversion-cache /work/cache/inv-hololens --shift \
    --label $name "${opts[@]}"
}
# Step 2, photometric-only drift (`--option preset=noise --option reprojection=false`) from the
# truth and from PnP, the first 11 pairs of holo-22 (PAIRS=... to change):
#   VARIANTS="baked bc" bash scripts/results_bakebias.sh drift   -> runs/bb/H11-<gt|pnp>-<name>
#   python scripts/compare_runs.py /work/runs9/base/H-pnp/results.json runs/bb/H11-gt-*/results.json
drift_run() {  # start, name, options...
  local start=$1 name=$2; shift 2
  local opts=()
  for o in "$@"; do opts+=(--option "$o"); done
  local out=runs/bb/${TAG:-H11}-$start-$name
  [ -f $out/table.md ] && return 0  # a finished run (an unfinished one resumes)
  /usr/bin/time -f "%U user %S sys %e wall" -o $out.time nice -n 10 $PY -m nerfels.cli eval ${DATASET:-../shared/data/hololens-000} \
    --pairs ${PAIRS:-/work/runs9/pairs/holo-22-first11.csv} --features ${FEATURES:-sift} \
    --match-cache ${MATCH_CACHE:-/work/cache/hololens-000-sift} --workers 1 --threads 1 --no-progress --method nerfels \
    --model ${MODEL:-assets/models/hololens-000/model.pt} --inversion-cache ${INV_CACHE:-/work/cache/inv-hololens} \
    --start $start --option preset=noise --option reprojection=false ${EXTRA:-} "${opts[@]}" --out $out
}
variant_opts() {  # name -> its options
  case $1 in
    baked) ;;
    mlp) echo renderer=mlp ;;
    bd) echo renderer=baked-density ;;
    bc) echo renderer=baked-colour ;;
    mlp-fixed) echo renderer=mlp mlp_view=fixed ;;
    bd-fixed) echo renderer=baked-density mlp_view=fixed ;;
    pervoxel) echo bake_colour=per_voxel ;;
    start) echo view_from=start ;;
    b64) echo bake_resolution=64 ;;
  esac
}
# Step 1b, the same shift with the Jacobian replaced by central differences over a finite
# step (STEPS="M,DEG ..."): the slope a solver sees, beside the exact derivative at the truth
#   bash scripts/results_bakebias.sh secant   -> runs/bb/f<M>-<name>.jsonl
case ${1:-shift} in
  secant)
    for step in ${STEPS:-0.001,0.05 0.005,0.2}; do
      for v in ${VARIANTS:-baked mlp bc bd}; do
        opts=(); for o in $(variant_opts $v); do opts+=("$o"); done
        tag=f${step%%,*}-$v
        rm -f runs/bb/$tag.jsonl
        nice -n 10 $PY scripts/render_fidelity.py ../shared/data/hololens-000 /work/runs9/pairs/holo-22.csv \
          runs/bb/$tag.jsonl --model assets/models/hololens-000/model.pt --max-pairs 8 --features sift \
          --match-cache /work/cache/hololens-000-sift --inversion-cache /work/cache/inv-hololens --shift \
          --fd-step $step --label "$v secant $step" $(for o in "${opts[@]}"; do echo --option $o; done)
      done
    done ;;
  drift)
    for v in ${VARIANTS:-baked bc bd mlp}; do
      for st in ${STARTS:-gt pnp}; do
        drift_run $st $v $(variant_opts $v)
      done
    done ;;
  shift)
    for v in ${VARIANTS:-baked mlp bd bc mlp-fixed bd-fixed pervoxel start}; do
      case $v in
        baked) shift_run baked ;;
        mlp) shift_run mlp renderer=mlp ;;
        bd) shift_run bd renderer=baked-density ;;
        bc) shift_run bc renderer=baked-colour ;;
        mlp-fixed) shift_run mlp-fixed renderer=mlp mlp_view=fixed ;;
        bd-fixed) shift_run bd-fixed renderer=baked-density mlp_view=fixed ;;
        pervoxel) shift_run pervoxel bake_colour=per_voxel ;;
        start) shift_run start view_from=start ;;
        mlp-s*) shift_run $v renderer=mlp render_coarse=${v#mlp-s} ;;  # samples per ray
        baked-s*) shift_run $v render_coarse=${v#baked-s} ;;
        b64) shift_run b64 bake_resolution=64 ;;
        b64-s*) shift_run $v bake_resolution=64 render_coarse=${v#b64-s} ;;
      esac
    done ;;
esac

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
case ${1:-shift} in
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
      esac
    done ;;
esac

#!/usr/bin/env bash
# docs/results.md §3.45: coarse-to-fine positional encoding (pe_anneal) for the Nerfels' MLP,
# photometric only, started at PnP, the first 11 pairs of holo-22:
#   SCHED="6,8" bash scripts/results_anneal.sh        -> runs/anneal/H11-pnp-<renderer>-a<SCHED>
#   nerfels compare runs/anneal/H11-pnp-mlp-a6,8 --baseline /work/runs9/base/H-pnp
set -euo pipefail
PY=${PYTHON:-/work/main/.venv/bin/python}
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
mkdir -p runs/anneal
R=${RENDERER:-mlp}
out=runs/anneal/${TAG:-H11}-${START:-pnp}-$R-a${SCHED:-none}
[ -f $out/table.md ] && exit 0
anneal=(); [ -n "${SCHED:-}" ] && anneal=(--option pe_anneal=$SCHED)
/usr/bin/time -f "%U user %S sys %e wall" -o $out.time nice -n 10 $PY -m nerfels.cli eval ${DATASET:-../shared/data/hololens-000} \
  --pairs ${PAIRS:-/work/runs9/pairs/holo-22-first11.csv} --features ${FEATURES:-sift} \
  --match-cache ${MATCH_CACHE:-/work/cache/hololens-000-sift} --workers 1 --threads 1 --no-progress --method nerfels \
  --model ${MODEL:-assets/models/hololens-000/model.pt} --inversion-cache ${INV_CACHE:-/work/cache/inv-hololens} \
  --start ${START:-pnp} ${OBJ:---option preset=noise --option reprojection=false} --option renderer=$R \
  "${anneal[@]}" ${EXTRA:-} --out $out

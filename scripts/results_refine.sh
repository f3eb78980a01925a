#!/usr/bin/env bash
# Reproduces docs/results.md §3 (issue 5): PnP vs PnP + Nerfels / simulated Nerfels /
# colour / planar refinement.
#
# Usage: bash scripts/results_refine.sh [STAGE ...]
#   stages (default: all, in this order):
#     synth     the synthetic experiment: gt matches at 0/1/2/4/8 px keypoint noise on
#               the 20 pairs runs/results/pairs/synth-s0-20.csv: pnp, nerfels, simulated
#     sweep     lambda_photo sweep at 4 px (nerfels and simulated)
#     sift      both real sequences, 120 pairs each, sift: nerfels, colour, planar
#     learned   the first $LEARNED_PAIRS pairs of each real sequence with disk and
#               aliked+lightglue: pnp, nerfels, colour, planar (matches computed once,
#               kept in the --match-cache)
#     mlp       baked vs MLP renderer on 5 pairs of each real sequence (nerfels, sift)
#     report    compare tables/figures, runtime table, docs/figures/refine-*.png
# Needs: runs/results/synth-s0 and runs/results/pairs/*.csv (scripts/results_pnp.sh,
# scripts/results_simulated.sh), the models of scripts/results_train.sh
# (runs/train/{synth,holo,kitchen}-cpu/model.pt) and ../shared/data.
# Every eval resumes: rerunning the script skips pairs already done.
set -euo pipefail
DATA=${DATA:-../shared/data}
RES=${RES:-runs/results}
OUT=${OUT:-$RES/refine}
N=${NERFELS:-.venv/bin/nerfels}
PY=${PYTHON:-.venv/bin/python}
WORKERS=${WORKERS:-2}
LEARNED_PAIRS=${LEARNED_PAIRS:-20}
CACHE=${CACHE:-$OUT/match-cache}
SYNTH=$RES/synth-s0
SYNTH_PAIRS=$RES/pairs/synth-s0-20.csv
SYNTH_MODEL=runs/train/synth-cpu/model.pt
# The synthetic runs use the paper's synthetic lambda (1e4) with 200 iterations, not the
# paper's 1000: 1000 cost 26 s per pair here (22 s of it refining), 5x the budget; the
# learning rate decays 0.8 per 100 iterations, so iterations past 200 move the pose little.
SYNTH_JOINT=(--option preset=paper-synthetic --option iters=200)
declare -A MODEL=([hololens-000]=runs/train/holo-cpu/model.pt [7scenes-redkitchen]=runs/train/kitchen-cpu/model.pt)

ev() {  # ev DATASET PAIRS OUTDIR ARGS...: one resumable nerfels eval
  local ds=$1 pairs=$2 out=$3
  shift 3
  echo "== $(date +%T) $out" >&2
  "$N" eval "$ds" --pairs "$pairs" --out "$out" --workers "$WORKERS" --threads 1 --no-progress "$@" > /dev/null
}

stage_synth() {
  for n in 0 1 2 4 8; do
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/pnp-noise$n" --method pnp --features gt --keypoint-noise $n
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/simulated-noise$n" --method simulated --features gt --keypoint-noise $n \
      "${SYNTH_JOINT[@]}"
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/nerfels-noise$n" --method nerfels --model "$SYNTH_MODEL" \
      --features gt --keypoint-noise $n "${SYNTH_JOINT[@]}"
  done
}

stage_sweep() {
  for lam in 1e3 1e5 1e6; do
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/simulated-noise4-lambda$lam" --method simulated --features gt \
      --keypoint-noise 4 "${SYNTH_JOINT[@]}" --option lambda_photo=$lam
    ev "$SYNTH" "$SYNTH_PAIRS" "$OUT/synth/nerfels-noise4-lambda$lam" --method nerfels --model "$SYNTH_MODEL" \
      --features gt --keypoint-noise 4 "${SYNTH_JOINT[@]}" --option lambda_photo=$lam
  done
}

stage_sift() {
  for ds in hololens-000 7scenes-redkitchen; do
    ev "$DATA/$ds" "$RES/pairs/$ds.csv" "$OUT/$ds-sift-nerfels" --method nerfels --model "${MODEL[$ds]}" --features sift
    for m in colour planar; do
      ev "$DATA/$ds" "$RES/pairs/$ds.csv" "$OUT/$ds-sift-$m" --method $m --features sift
    done
  done
}

stage_learned() {
  for ds in hololens-000 7scenes-redkitchen; do
    for f in disk aliked+lightglue; do
      # pnp first: it fills the matches cache the refining methods then read.
      ev "$DATA/$ds" "$RES/pairs/$ds.csv" "$OUT/$ds-$f-pnp" --method pnp --features $f \
        --max-pairs "$LEARNED_PAIRS" --match-cache "$CACHE"
      ev "$DATA/$ds" "$RES/pairs/$ds.csv" "$OUT/$ds-$f-nerfels" --method nerfels --model "${MODEL[$ds]}" \
        --features $f --max-pairs "$LEARNED_PAIRS" --match-cache "$CACHE"
      for m in colour planar; do
        ev "$DATA/$ds" "$RES/pairs/$ds.csv" "$OUT/$ds-$f-$m" --method $m --features $f \
          --max-pairs "$LEARNED_PAIRS" --match-cache "$CACHE"
      done
    done
  done
}

stage_mlp() {
  for ds in hololens-000 7scenes-redkitchen; do
    # The first 5 pairs whose sift PnP succeeded (a failed PnP has no refinement to compare).
    "$PY" - "$RES/pnp/$ds-sift/results.json" "$OUT/pairs/$ds-mlp5.csv" <<'EOF'
import csv, json, sys
from pathlib import Path
ok = [(p["ref"], p["query"]) for p in json.load(open(sys.argv[1]))["pairs"] if p["status"] == "ok"][:5]
Path(sys.argv[2]).parent.mkdir(parents=True, exist_ok=True)
with open(sys.argv[2], "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["ref", "query", "overlap", "rot_deg", "trans_m"])
    w.writerows([[r, q, "", "", ""] for r, q in ok])
EOF
    for r in baked mlp; do
      ev "$DATA/$ds" "$OUT/pairs/$ds-mlp5.csv" "$OUT/mlp/$ds-$r" --method nerfels --model "${MODEL[$ds]}" \
        --features sift --option renderer=$r
    done
  done
  "$PY" scripts/refine_baked_vs_mlp.py --out "$OUT/mlp" \
    "$OUT/mlp/hololens-000-baked" "$OUT/mlp/hololens-000-mlp" \
    "$OUT/mlp/7scenes-redkitchen-baked" "$OUT/mlp/7scenes-redkitchen-mlp"
}

stage_report() {
  local runs=()
  for n in 0 1 2 4 8; do runs+=("$OUT/synth/pnp-noise$n" "$OUT/synth/nerfels-noise$n" "$OUT/synth/simulated-noise$n"); done
  "$N" compare "${runs[@]}" --out "$OUT/synth/compare"
  for ds in hololens-000 7scenes-redkitchen; do
    "$N" compare "$RES/pnp/$ds-sift" "$OUT/$ds-sift-nerfels" "$OUT/$ds-sift-colour" "$OUT/$ds-sift-planar" \
      --out "$OUT/$ds-sift-compare"
    for f in disk aliked+lightglue; do
      [ -f "$OUT/$ds-$f-planar/results.json" ] || continue
      "$N" compare "$OUT/$ds-$f-pnp" "$OUT/$ds-$f-nerfels" "$OUT/$ds-$f-colour" "$OUT/$ds-$f-planar" \
        --out "$OUT/$ds-$f-compare"
    done
  done
  "$PY" scripts/refine_report.py --res "$RES" --out "$OUT" --figures docs/figures
}

stages=("$@")
[ ${#stages[@]} -gt 0 ] || stages=(synth sweep sift learned mlp report)
for s in "${stages[@]}"; do
  "stage_$s"
done

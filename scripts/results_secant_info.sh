#!/bin/bash
# docs/results.md §3.49: the first 4 pairs of holo-22, the shipped textured HoloLens model (MLP and bake),
# photometric only from the truth, each term's figures at the truth exact against secant (1 mm, 4 mm);
# then planar and simulated (the raw patches, no model) at 4 mm.  OUT (default runs/s49) gets one diagnose folder per run; resumes.
#   bash scripts/results_secant_info.sh && python scripts/secant_info_report.py runs/s49/*/diagnosis.json
#   python scripts/secant_info_report.py runs/s49/planar/*/diagnosis.json runs/s49/simulated/*/diagnosis.json
set -e
OUT=${OUT:-runs/s49}
PYTHON=${PYTHON:-python}
PAIRS=${PAIRS:-/work/runs9/pairs/holo-22.csv}
DATA=${DATA:-../shared/data/hololens-000}
N=${N:-4}
CLI="env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 nice -n 10 $PYTHON -m nerfels.cli diagnose $DATA"
COMMON="--features sift --match-cache /work/cache/hololens-000-sift --start gt --option preset=noise \
  --option reprojection=false --slice-n 3 --threads 1"
mkdir -p "$OUT/planar" "$OUT/simulated"
tail -n +2 "$PAIRS" | head -"$N" | while IFS=, read -r ref q rest; do
  for R in mlp baked; do
    for H in 0.001 0.004; do
      out=$OUT/$R-$H-$ref-$q
      [ -f "$out/diagnosis.json" ] && continue
      /usr/bin/time -f "%U user s %e wall s" $CLI --ref "$ref" --query "$q" $COMMON --method nerfels \
        --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens \
        --option renderer=$R --fd-step $H --out "$out" > "$out.log" 2>&1
    done
  done
  for M in planar simulated; do
    out=$OUT/$M/$M-0.004-$ref-$q
    [ -f "$out/diagnosis.json" ] || $CLI --ref "$ref" --query "$q" $COMMON --method $M --fd-step 0.004 \
      --out "$out" > "$out.log" 2>&1
  done
done

#!/usr/bin/env bash
# docs/results.md §3.54 "The Nerfels' geometry and their bias (session 13)": every run and table.
#   bash scripts/results_invdepth.sh floor        # table 1: planar / simulated from the truth (reuses §3.41's runs)
#   bash scripts/results_invdepth.sh planar-check # planar and simulated re-run here on the first 4 pairs (are §3.41's runs still main's?)
#   bash scripts/results_invdepth.sh perpair      # table 2: per-pair depth error against drift (Spearman)
#   bash scripts/results_invdepth.sh rays-tight tight-gt  # table 3: a tighter inversion on the first 8 pairs
#   bash scripts/results_invdepth.sh report       # the tables from the files above
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-/work/main/.venv/bin/python}
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
OUT=${OUT:-runs/id}
mkdir -p "$OUT"
[ -d "$OUT/inv" ] || cp -r /work/cache/inv-demo-room-clean "$OUT/inv"
source scripts/runs.sh  # ev OUT ARGS (skipped when complete; nice, one thread, OUT.time), cpu OUT
P20=/work/runs9/pairs/synth-20.csv
P8=$OUT/synth-first8.csv
[ -f "$P8" ] || head -9 $P20 > "$P8"    # the header and the first 8 pairs
P4=$OUT/synth-first4.csv
[ -f "$P4" ] || head -5 $P20 > "$P4"
ROOMD="/work/runs9/demo-room --features sift --match-cache /work/cache/demo-room-sift --workers 1 --threads 1"
PHOTO="--start gt --option preset=noise --option reprojection=false"
NERF="--method nerfels --model assets/demo/model.pt --inversion-cache $OUT/inv"
# the tighter inversion: the `depth` preset (depth weight 0.5, one hypothesis) with 4x the steps
# and 2x the rays a step (there is no depth-weight option: InversionConfig.depth_weight is fixed by the preset)
TIGHT="--option inversion_preset=depth --option inversion_iters=64 --option inversion_rays=1024"
R=/work/runs11-saved/roomdensity/rd           # §3.44: bake-gt, bc-gt
PL=/work/runs11-saved/planted/planted/ev      # §3.41: clean-{pnp,planar,simulated,nerfels}
BU=/work/wt-bakeunbias/runs/bu                # §3.51: rays-depth.jsonl, rays-ref.jsonl, rays-invdepth.jsonl, invd-gt
PNP=/work/runs10/room-clean-sift-pnp
for step in "$@"; do
  case $step in
    planar-check) ev "$OUT/planar-gt-4" $ROOMD --pairs $P4 --method planar $PHOTO
                  ev "$OUT/simulated-gt-4" $ROOMD --pairs $P4 --method simulated $PHOTO
                  $PY scripts/invdepth_perpair.py --same "$OUT/planar-gt-4/results.json" $PL/clean-planar/results.json
                  $PY scripts/invdepth_perpair.py --same "$OUT/simulated-gt-4/results.json" $PL/clean-simulated/results.json ;;
    rays-tight) nice -n 10 $PY scripts/bake_rays.py /work/runs9/demo-room $P20 "$OUT/rays-tight.jsonl" \
                  --match-cache /work/cache/demo-room-sift --inversion-cache $OUT/inv --max-pairs 8 \
                  --option inversion_preset=depth --option inversion_iters=64 --option inversion_rays=1024 ;;
    tight-gt) ev "$OUT/tight-gt" $ROOMD --pairs $P8 $NERF $PHOTO $TIGHT ;;
    floor)
      $PY -m nerfels.cli compare $PL/clean-planar $PL/clean-simulated $R/bake-gt $R/bc-gt --baseline $PNP --out "$OUT/cmp-floor-pnp"
      $PY -m nerfels.cli compare $PL/clean-planar $PL/clean-simulated $R/bc-gt --baseline $R/bake-gt --out "$OUT/cmp-floor-bake" ;;
    perpair) $PY scripts/invdepth_perpair.py $BU/rays-depth.jsonl $BU/rays-ref.jsonl \
               --run bake-gt=$R/bake-gt/results.json --run bc-gt=$R/bc-gt/results.json \
               --run planar-gt=$PL/clean-planar/results.json --run simulated-gt=$PL/clean-simulated/results.json \
               --run pnp=$PNP/results.json --table ;;
    report)
      $PY scripts/bake_rays.py --report "$OUT/rays-tight.jsonl"
      head -8 $BU/rays-ref.jsonl > "$OUT/rays-ref-first8.jsonl"
      $PY scripts/bake_rays.py --report "$OUT/rays-ref-first8.jsonl"
      $PY scripts/bake_rays.py --report $BU/rays-invdepth.jsonl
      $PY -m nerfels.cli compare "$OUT/tight-gt" $BU/invd-gt $R/bake-gt --baseline $PNP --out "$OUT/cmp-tight-pnp"
      $PY -m nerfels.cli compare "$OUT/tight-gt" $BU/invd-gt --baseline $R/bake-gt --out "$OUT/cmp-tight-bake"
      echo "tight-gt: $(cpu "$OUT/tight-gt") CPU s (user + system) over 8 pairs" ;;
    *) echo "unknown step $step" >&2; exit 2 ;;
  esac
done

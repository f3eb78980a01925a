#!/usr/bin/env bash
# docs/results.md §3.51 "Where the bake's minimum goes (session 13)": every run and table.
#   bash scripts/results_bakeunbias.sh rays              # table 1: each field against the MLP, per ray at the truth
#   bash scripts/results_bakeunbias.sh rays-depth        # table 1b: each field's depth against the query's depth map
#   bash scripts/results_bakeunbias.sh rays-ref          # table 1b's MLP and bake rows, and the same in the reference
#   bash scripts/results_bakeunbias.sh rays-invdepth invd-gt invd-pnp  # table 4: the Nerfels inverted by the `depth` preset
#   bash scripts/results_bakeunbias.sh prof prof2        # table 2: each field's cost on the line truth -> the bake's end
#   bash scripts/results_bakeunbias.sh bake-gt raw-gt raw-pnp b64-gt b64-pnp   # table 3: the room, photometric only
#   bash scripts/results_bakeunbias.sh report            # the tables from the files above
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-/work/main/.venv/bin/python}
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
OUT=${OUT:-runs/bu}
mkdir -p "$OUT"
[ -d "$OUT/inv" ] || cp -r /work/cache/inv-demo-room-clean "$OUT/inv"
ROOM="/work/runs9/demo-room --pairs /work/runs9/pairs/synth-20.csv --features sift --match-cache /work/cache/demo-room-sift"
ROOM="$ROOM --inversion-cache $OUT/inv --workers 1 --threads 1 --method nerfels --model assets/demo/model.pt"
PHOTO="--option preset=noise --option reprojection=false"
R=/work/runs11-saved/roomdensity/rd     # §3.44's runs: bake-{gt,pnp}, bc-{gt,pnp}
PNP=/work/runs10/room-clean-sift-pnp
CACHE="--match-cache /work/cache/demo-room-sift --inversion-cache $OUT/inv"
source scripts/runs.sh  # ev OUT ARGS (skipped when complete; nice, one thread, OUT.time), cpu OUT
room() {  # NAME START OPTIONS...
  local name=$1 start=$2; shift 2
  local s=""; [ "$start" = gt ] && s="--start gt"
  ev "$OUT/$name" $ROOM $PHOTO $s "$@"
}
for step in "$@"; do
  case $step in
    rays) nice -n 10 $PY scripts/bake_rays.py /work/runs9/demo-room /work/runs9/pairs/synth-20.csv "$OUT/rays.jsonl" \
            $CACHE --max-pairs ${RAYS_PAIRS:-8} --bake raw=density=raw --bake r64=resolution=64 --shift 0.001,0.004,0.01 ;;
    rays-depth) nice -n 10 $PY scripts/bake_rays.py /work/runs9/demo-room /work/runs9/pairs/synth-20.csv \
                  "$OUT/rays-depth.jsonl" $CACHE --bake raw=density=raw --bake r64=resolution=64 ;;
    rays-ref) nice -n 10 $PY scripts/bake_rays.py /work/runs9/demo-room /work/runs9/pairs/synth-20.csv \
                "$OUT/rays-ref.jsonl" $CACHE ;;   # rays-depth's depth table with the reference view added
    rays-invdepth) nice -n 10 $PY scripts/bake_rays.py /work/runs9/demo-room /work/runs9/pairs/synth-20.csv \
                     "$OUT/rays-invdepth.jsonl" $CACHE --max-pairs 8 --option inversion_preset=depth ;;
    prof) nice -n 10 $PY scripts/bake_profile.py /work/runs9/demo-room /work/runs9/pairs/synth-20.csv \
            "$OUT/prof-bake-gt.jsonl" --to $R/bake-gt/results.json --field bake= --field bc=renderer=baked-colour \
            --s=-1,-0.5,-0.25,0,0.25,0.5,0.75,1,1.25,1.5,2 $CACHE ;;
    prof2) nice -n 10 $PY scripts/bake_profile.py /work/runs9/demo-room /work/runs9/pairs/synth-20.csv \
             "$OUT/prof2-bake-gt.jsonl" --to $R/bake-gt/results.json --field mlp=renderer=mlp \
             --field bake-m95=@mask=0.95 --field bc-m95=renderer=baked-colour,@mask=0.95 \
             --field raw=bake_density=raw --field b64=bake_resolution=64 --s=-1,-0.5,0,0.5,1,1.5,2 $CACHE ;;
    bake-gt) room bake-gt gt ;;
    raw-gt) room raw-gt gt --option bake_density=raw ;;
    raw-pnp) room raw-pnp pnp --option bake_density=raw ;;
    b64-gt) room b64-gt gt --option bake_resolution=64 ;;
    b64-pnp) room b64-pnp pnp --option bake_resolution=64 ;;
    invd-gt) room invd-gt gt --option inversion_preset=depth ;;  # the Nerfels inverted by the `depth` preset
    invd-pnp) room invd-pnp pnp --option inversion_preset=depth ;;
    report)
      $PY scripts/bake_rays.py --report "$OUT/rays.jsonl"
      $PY scripts/bake_rays.py --report "$OUT/rays-depth.jsonl"
      $PY scripts/bake_rays.py --report "$OUT/rays-ref.jsonl"
      $PY scripts/bake_rays.py --report "$OUT/rays-invdepth.jsonl"
      $PY scripts/bake_profile.py --report "$OUT/prof-bake-gt.jsonl"
      $PY scripts/bake_profile.py --report "$OUT/prof2-bake-gt.jsonl"
      $PY scripts/start_pull.py $PNP/results.json $R/bake-gt/results.json $R/bake-pnp/results.json \
        "$OUT/raw-gt/results.json" "$OUT/raw-pnp/results.json" "$OUT/b64-gt/results.json" "$OUT/b64-pnp/results.json" \
        $R/bc-gt/results.json $R/bc-pnp/results.json
      $PY -m nerfels.cli compare --overwrite "$OUT/raw-gt" "$OUT/raw-pnp" "$OUT/b64-gt" "$OUT/b64-pnp" --baseline $PNP --out "$OUT/cmp-pnp"
      $PY -m nerfels.cli compare --overwrite "$OUT/raw-gt" "$OUT/b64-gt" "$OUT/bake-gt" "$OUT/invd-gt" --baseline $R/bake-gt --out "$OUT/cmp-bake-gt"
      $PY -m nerfels.cli compare --overwrite "$OUT/invd-gt" "$OUT/invd-pnp" --baseline $PNP --out "$OUT/cmp-pnp-invd"
      $PY -m nerfels.cli compare --overwrite "$OUT/invd-pnp" --baseline $R/bake-pnp --out "$OUT/cmp-bake-pnp-invd"
      $PY scripts/start_pull.py $PNP/results.json "$OUT/invd-gt/results.json" "$OUT/invd-pnp/results.json"
      $PY -m nerfels.cli compare --overwrite "$OUT/raw-pnp" "$OUT/b64-pnp" --baseline $R/bake-pnp --out "$OUT/cmp-bake-pnp"
      for r in bake-gt raw-gt raw-pnp b64-gt b64-pnp invd-gt invd-pnp; do echo "$r: $(cpu "$OUT/$r") CPU s (user + system) over the 20 pairs"; done ;;
    *) echo "unknown step $step" >&2; exit 2 ;;
  esac
done

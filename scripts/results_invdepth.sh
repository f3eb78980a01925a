#!/usr/bin/env bash
# docs/results.md §3.54 "The Nerfels' geometry and their bias (session 13)": every run and table.
#   bash scripts/results_invdepth.sh floor        # table 1: planar / simulated from the truth (reuses §3.41's runs)
#   bash scripts/results_invdepth.sh planar-check # planar and simulated re-run here on the first 4 pairs (are §3.41's runs still main's?)
#   bash scripts/results_invdepth.sh perpair      # table 2: per-pair depth error against drift (Spearman)
#   bash scripts/results_invdepth.sh rays-tight tight-gt rays-tight2 tight2-gt  # table 3: tighter inversions, first 8 pairs
#   bash scripts/results_invdepth.sh prof-tight   # table 3c: the tight Nerfels' cost toward the bake's end
#   bash scripts/results_invdepth.sh sub8 perpair8 report      # the tables from the files above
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
    rays-tight2) nice -n 10 $PY scripts/bake_rays.py /work/runs9/demo-room $P20 "$OUT/rays-tight2.jsonl" \
                   --match-cache /work/cache/demo-room-sift --inversion-cache $OUT/inv --max-pairs 8 \
                   --option inversion_preset=depth --option inversion_iters=128 --option inversion_rays=1024 ;;
    tight2-gt) ev "$OUT/tight2-gt" $ROOMD --pairs $P8 $NERF $PHOTO --option inversion_preset=depth \
                 --option inversion_iters=128 --option inversion_rays=1024 ;;
    floor)
      $PY -m nerfels.cli compare --overwrite $PL/clean-planar $PL/clean-simulated $R/bake-gt $R/bc-gt --baseline $PNP --out "$OUT/cmp-floor-pnp"
      $PY -m nerfels.cli compare --overwrite $PL/clean-planar $PL/clean-simulated $R/bc-gt --baseline $R/bake-gt --out "$OUT/cmp-floor-bake" ;;
    perpair) $PY scripts/invdepth_perpair.py $BU/rays-depth.jsonl $BU/rays-ref.jsonl \
               --run bake-gt=$R/bake-gt/results.json --run bc-gt=$R/bc-gt/results.json \
               --run planar-gt=$PL/clean-planar/results.json --run simulated-gt=$PL/clean-simulated/results.json \
               --run pnp=$PNP/results.json --table --cross \
               --fall bake=$BU/prof-bake-gt.jsonl:bake --fall bc=$BU/prof-bake-gt.jsonl:bc --fall mlp=$BU/prof2-bake-gt.jsonl:mlp ;;
    prof-tight)  # the tight Nerfels' cost on §3.51's line from the truth to the (default) bake's end
      T=inversion_preset=depth,inversion_iters=64,inversion_rays=1024
      nice -n 10 $PY scripts/bake_profile.py /work/runs9/demo-room $P20 "$OUT/prof-tight.jsonl" --max-pairs 8 \
        --to $R/bake-gt/results.json --field tight=$T --field tight-bc=$T,renderer=baked-colour \
        --s=-1,-0.5,0,0.5,1,1.5,2 --match-cache /work/cache/demo-room-sift --inversion-cache $OUT/inv
      # the tight Nerfels toward their own run's end, and the default Nerfels toward that end
      nice -n 10 $PY scripts/bake_profile.py /work/runs9/demo-room $P20 "$OUT/prof-tight-own.jsonl" --max-pairs 8 \
        --to "$OUT/tight-gt/results.json" --field tight=$T --field tight-bc=$T,renderer=baked-colour \
        --field bake= --field bc=renderer=baked-colour \
        --s=-1,-0.5,0,0.5,1,1.5,2 --match-cache /work/cache/demo-room-sift --inversion-cache $OUT/inv
      $PY scripts/bake_profile.py --report "$OUT/prof-tight-own.jsonl"
      head -8 $BU/prof-bake-gt.jsonl > "$OUT/prof-default-first8.jsonl"
      $PY scripts/bake_profile.py --report "$OUT/prof-tight.jsonl"
      $PY scripts/bake_profile.py --report "$OUT/prof-default-first8.jsonl" ;;
    sub8)  # the first 8 pairs of the 20-pair runs, for the compare tables over the same 8
      for r in $R/bake-gt $R/bc-gt $BU/invd-gt $PNP; do
        $PY scripts/invdepth_perpair.py --subset $r/results.json $P8 "$OUT/sub8/$(basename $r)/results.json"
      done ;;
    perpair8)  # table 3b: each of the 8 pairs' MLP depth error and drift under the three inversions
      $PY - "$BU" "$OUT" <<'PYEOF'
import sys
sys.path.insert(0, "scripts")
from invdepth_perpair import load_rays, load_run
bu, out = sys.argv[1:3]
inv = [("depth-lean", f"{bu}/rays-depth.jsonl", f"{out}/sub8/bake-gt/results.json"),
       ("depth", f"{bu}/rays-invdepth.jsonl", f"{out}/sub8/invd-gt/results.json"),
       ("tight", f"{out}/rays-tight.jsonl", f"{out}/tight-gt/results.json"),
       ("tight2", f"{out}/rays-tight2.jsonl", f"{out}/tight2-gt/results.json")]
rays = {n: load_rays([r]) for n, r, _ in inv}
runs = {n: load_run(j) for n, _, j in inv}
print("| pair | " + " | ".join(f"{n}: MLP \\|depth error\\| mm, drift R / t" for n, _, _ in inv) + " |")
print("|---" * (1 + len(inv)) + "|")
for k in rays["tight"]:
    cells = [f"{rays[n][k]['mlp']['absmed_mm']:.1f}, {runs[n][k][0]:.3f} / {runs[n][k][1]:.2f}" for n, _, _ in inv]
    print(f"| {k[0][-3:]}->{k[1][-3:]} | " + " | ".join(cells) + " |")
PYEOF
      ;;
    report)
      $PY scripts/bake_rays.py --report "$OUT/rays-tight.jsonl"
      $PY scripts/bake_rays.py --report "$OUT/rays-tight2.jsonl"
      head -8 $BU/rays-ref.jsonl > "$OUT/rays-ref-first8.jsonl"
      $PY scripts/bake_rays.py --report "$OUT/rays-ref-first8.jsonl"
      $PY scripts/bake_rays.py --report $BU/rays-invdepth.jsonl
      S8=$OUT/sub8
      $PY -m nerfels.cli compare --overwrite "$OUT/tight-gt" "$OUT/tight2-gt" $S8/invd-gt $S8/bake-gt $S8/bc-gt --baseline $S8/room-clean-sift-pnp --out "$OUT/cmp-tight-pnp"
      $PY -m nerfels.cli compare --overwrite "$OUT/tight-gt" "$OUT/tight2-gt" $S8/invd-gt --baseline $S8/bake-gt --out "$OUT/cmp-tight-bake"
      $PY -m nerfels.cli compare --overwrite "$OUT/tight-gt" "$OUT/tight2-gt" --baseline $S8/invd-gt --out "$OUT/cmp-tight-invd"
      $PY scripts/invdepth_perpair.py "$OUT/rays-tight.jsonl" --run tight-gt="$OUT/tight-gt/results.json" --table
      $PY scripts/invdepth_perpair.py "$OUT/rays-tight2.jsonl" --run tight2-gt="$OUT/tight2-gt/results.json" --table
      $PY scripts/invdepth_perpair.py $BU/rays-invdepth.jsonl --run invd-gt=$S8/invd-gt/results.json --table
      for r in tight-gt tight2-gt planar-gt-4 simulated-gt-4; do echo "$r: $(cpu "$OUT/$r") CPU s (user + system)"; done ;;
    *) echo "unknown step $step" >&2; exit 2 ;;
  esac
done

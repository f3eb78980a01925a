#!/usr/bin/env bash
# Reproduces docs/results.md §3.43 (issue 20's goals judged pairwise, session 11): the runs this
# section made, then `nerfels compare --baseline` on them and on the shared session-9 baselines.
#   OUT (runs/s11): where the runs and the comparisons go;  B (/work/runs9/base): the shared
#   PnP and photometric-only-from-the-truth runs (main 481812a);  REF: §3.39's per-frame reference.
# Every eval: --workers 1 --threads 1 under nice -n 10; a finished run (complete) is kept.
# Usage: bash scripts/results_paired.sh            (from the repository root)
set -euo pipefail
OUT=${OUT:-runs/s11}; B=${B:-/work/runs9/base}; P=${P:-/work/runs9/pairs}
REF=${REF:-/work/runs10-saved/pgt/pgt/H-ref-poses.json}
N=${NERFELS:-nerfels}
mkdir -p "$OUT"
H="../shared/data/hololens-000 --pairs $P/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress"
K="../shared/data/7scenes-redkitchen --pairs $P/kitchen-20.csv --features sift --match-cache /work/cache/7scenes-redkitchen-sift --workers 1 --threads 1 --no-progress"
S="/work/runs9/demo-room --pairs $P/synth-20.csv --features gt --keypoint-noise 8 --workers 1 --threads 1 --no-progress"
ev() { local out=$1; shift; if grep -q '"complete": true' "$out/results.json" 2>/dev/null; then return; fi
  echo "== $(date +%T) $out" >&2
  /usr/bin/time -f "%U user %S sys %e wall" -o "$out.time" nice -n 10 $N eval "$@" --out "$out" > "$out.log" 2>&1; }
# goal 1: direct from the truth, photometric only (the others are $B/?-{planar,simulated,nerfels}-gt)
for seq in H K S; do eval "A=\$$seq"; ev $OUT/$seq-direct-gt $A --method direct --start gt --option reprojection=false; done
# goal 1: each method started at the reference (§3.39 ran these through scripts/pseudo_gt.py refine)
R="--start $REF --option reprojection=false"
ev $OUT/H-direct-fromref $H --method direct $R
for m in planar simulated; do ev $OUT/H-$m-fromref $H --method $m $R --option preset=noise; done
ev $OUT/H-nerfels-fromref $H --method nerfels $R --option preset=noise --model assets/models/hololens-000/model.pt \
  --inversion-cache /work/cache/inv-hololens
# goals 2/3: the defaults from PnP
for seq in H K S; do eval "A=\$$seq"; for m in direct planar simulated colour; do ev $OUT/$seq-$m-def $A --method $m; done; done
ev $OUT/H-nerfels-def $H --method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens
ev $OUT/K-nerfels-def $K --method nerfels --model assets/models/7scenes-redkitchen/model.pt --inversion-cache $OUT/inv-kitchen
ev $OUT/S-nerfels-def $S --method nerfels --model assets/demo/model.pt --inversion-cache $OUT/inv-room
# the comparisons (2000 bootstrap draws, seed 0, 90% intervals: the defaults)
C="$N compare --overwrite"
for s in H K S; do
  $C $B/$s-pnp $B/$s-{planar,simulated,nerfels}-gt $OUT/$s-direct-gt --baseline $B/$s-pnp --line 0.75 --out $OUT/cmp-$s-g1 > /dev/null
  $C $B/$s-pnp $OUT/$s-{nerfels,direct,planar,simulated,colour}-def --baseline $B/$s-pnp --line 0.85 --out $OUT/cmp-$s-g2 > /dev/null
done
$C $B/H-pnp $B/H-{planar,simulated,nerfels}-gt $OUT/H-direct-gt --baseline $B/H-pnp --line 0.75 --reference $REF --out $OUT/cmp-H-g1-ref > /dev/null
$C $B/H-pnp $OUT/H-{planar,simulated,nerfels,direct}-fromref --baseline $B/H-pnp --line 0.75 --reference $REF --out $OUT/cmp-H-g1-fromref > /dev/null
$C $B/H-pnp $OUT/H-{nerfels,direct,planar,simulated,colour}-def --baseline $B/H-pnp --line 0.85 --reference $REF --out $OUT/cmp-H-g2-ref > /dev/null
echo "tables in $OUT/cmp-*/table.md" >&2
# goal 3: the raised medians, Holm over the 30 tests of the three tables
${PYTHON:-python} scripts/paired_family.py HoloLens=$OUT/cmp-H-g2/compare.json redkitchen=$OUT/cmp-K-g2/compare.json \
  room=$OUT/cmp-S-g2/compare.json --raised
# goal 1, §1b: the photometric minima against the shipped nerfels' on the same pairs
$C $B/H-nerfels-gt $B/H-{planar,simulated}-gt $OUT/H-direct-gt --baseline $B/H-nerfels-gt --out $OUT/cmp-H-g1-nerfels > /dev/null
$C $OUT/H-nerfels-fromref $OUT/H-{planar,simulated,direct}-fromref --baseline $OUT/H-nerfels-fromref --reference $REF \
  --out $OUT/cmp-H-g1-nerfels-fromref > /dev/null
# §3: more pairs, holo-150.csv (PnP solves 102 of 150): goal 2 from PnP, goal 1 from the truth
H150="../shared/data/hololens-000 --pairs $P/holo-150.csv --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress"
NM="--model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens"
ev $OUT/H150-pnp $H150 --method pnp
for m in direct planar simulated; do ev $OUT/H150-$m-def $H150 --method $m; done
ev $OUT/H150-nerfels-def $H150 --method nerfels $NM
G="--start gt --option reprojection=false"
ev $OUT/H150-direct-gt $H150 --method direct $G
ev $OUT/H150-nerfels-gt $H150 --method nerfels $G --option preset=noise $NM
for m in planar simulated; do ev $OUT/H150-$m-gt $H150 --method $m $G --option preset=noise; done
$C $OUT/H150-pnp $OUT/H150-{nerfels,direct,planar,simulated}-def --baseline $OUT/H150-pnp --line 0.85 --out $OUT/cmp-H150-g2 > /dev/null
$C $OUT/H150-pnp $OUT/H150-{planar,simulated,nerfels,direct}-gt --baseline $OUT/H150-pnp --line 0.75 --out $OUT/cmp-H150-g1 > /dev/null
$C $OUT/H150-nerfels-gt $OUT/H150-{planar,simulated,direct}-gt --baseline $OUT/H150-nerfels-gt --out $OUT/cmp-H150-g1-nerfels > /dev/null
# §3: more redkitchen pairs, kitchen-250.csv (60 pairs, the 20 of kitchen-20 among them; PnP solves 52): goal 3
K60="../shared/data/7scenes-redkitchen --pairs $P/kitchen-250.csv --features sift --match-cache /work/cache/7scenes-redkitchen-sift --workers 1 --threads 1 --no-progress"
ev $OUT/K60-pnp $K60 --method pnp
for m in simulated direct planar; do ev $OUT/K60-$m-def $K60 --method $m; done
ev $OUT/K60-nerfels-def $K60 --method nerfels --model assets/models/7scenes-redkitchen/model.pt --inversion-cache $OUT/inv-kitchen
$C $OUT/K60-pnp $OUT/K60-{nerfels,direct,planar,simulated}-def --baseline $OUT/K60-pnp --line 0.85 --out $OUT/cmp-K60-g2 > /dev/null

#!/usr/bin/env bash
# docs/results.md §3.82: independent models, not fine-tunes of one.  Three HoloLens models trained from
# scratch with the shipped recipe's preset and mined set, by iteration count (4746, the shipped model's
# step count) on one thread, seeds 0 / 1 / 2; each run from the truth on holo-22 (24 Nerfels + bp, its own
# inversion cache), then the distance between the seeds' ends, each against PnP, and the mean of their ends
# (scripts/mean_ends.py) beside §3.80's eight fine-tunes.  Resumable; OUT=runs/s19 by default.
#
#   bash scripts/results_seeds19.sh            # train, run, report
#   STAGE=train bash scripts/results_seeds19.sh   # only the training
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/s19}
STAGE=${STAGE:-all}
SEEDS=${SEEDS:-0 1 2}
ITERS=${ITERS:-4746}
MINED=${MINED:-/work/runs18/tex/holo.mined.npz}
mkdir -p "$OUT/pairs"

for s in $SEEDS; do
  d=$OUT/seed$s
  if [ ! -f "$d/model.json" ]; then
    mkdir -p "$d"
    timed "$d" train "$PY" -m nerfels.cli train ../shared/data/hololens-000 --mined "$MINED" --out "$d/model.pt" \
      --preset textured --iters "$ITERS" --report-minutes 4 --seed "$s" --threads 1 --quiet --overwrite \
      > "$d/train.log" 2>&1
  fi
done
[ "$STAGE" = train ] && exit 0

H="../shared/data/hololens-000 --pairs /work/runs9/pairs/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift
   --workers 1 --threads 1 --no-progress"
BP="--option n_select=24 --option brightness=patch --option robust_photo=student-t"
GT="--option preset=noise --option reprojection=false --start gt"
# today's main against session 15's saved run of the shipped model (the first 3 pairs, same poses?)
head -4 /work/runs9/pairs/holo-22.csv > "$OUT/pairs/holo-22-first3.csv"
SHIPPED=/work/runs15-saved/bstH/bH/nrf24-bp-gt
ev $OUT/check/shipped-first3 $H --pairs "$OUT/pairs/holo-22-first3.csv" --method nerfels \
  --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens $BP $GT
for s in $SEEDS; do
  ev $OUT/ev/seed$s-nrf24-bp-gt $H --method nerfels --model $OUT/seed$s/model.pt \
    --inversion-cache $OUT/inv-seed$s $BP $GT
done
[ "$STAGE" = gt ] && exit 0

SEEDRUNS=$(for s in $SEEDS; do echo $OUT/ev/seed$s-nrf24-bp-gt; done)
FIVE="$SHIPPED /work/runs18/ens/it6000-nrf24-bp-gt /work/runs18/ctrl/holo22-nrf24-bp-gt
      /work/runs18/ens/it8000-nrf24-bp-gt /work/runs18/ens/it9000-nrf24-bp-gt"
OTHERS="/work/runs18-saved/pose18/p18/ev/holo22-pose-gt /work/runs18-saved/pose18/p18/ev/holo22-rep-t1-gt
        /work/runs18-saved/texture18/t18/tex31-gt"
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $SEEDRUNS --json $OUT/mean-seeds.json
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $SEEDRUNS $SHIPPED --json $OUT/mean-seeds-shipped.json
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $SEEDRUNS $FIVE $OTHERS --json $OUT/mean-all11.json
for s in $SEEDS; do
  PYTHONPATH=$PWD "$PY" -m nerfels.cli compare $OUT/ev/seed$s-nrf24-bp-gt --baseline /work/runs9/base/H-pnp \
    --line 0.75 --overwrite --out $OUT/cmp/seed$s-pnp
done
# do the independent models err the way the fine-tunes do?  the seeds' mean against the fine-tunes' mean,
# PnP and the oracle (the same pairs, error directions in the truth's chart)
for B in "$FIVE" /work/runs9/base/H-pnp /work/runs15-saved/bstH/bH/sim24-bp-gt; do
  PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $SEEDRUNS --vs $B | tail -3
done > $OUT/vs.txt
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $FIVE --vs /work/runs9/base/H-pnp | tail -3 >> $OUT/vs.txt
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $FIVE --vs /work/runs15-saved/bstH/bH/sim24-bp-gt | tail -3 >> $OUT/vs.txt
cat $OUT/vs.txt
# the models' render: val PSNR (512 held-out crops, masked) and cross-view PSNR from model.json
"$PY" - assets/models/hololens-000/model.json /work/runs18/tex/ctrl/model.json $(for s in $SEEDS; do echo $OUT/seed$s/model.json; done) <<'PYEOF'
import json, sys
print("| model | steps | val PSNR (masked, crops) | train PSNR | cross-view 0-5 / 5-10 / 10-20 deg | seed |")
print("|---|---|---|---|---|---|")
for p in sys.argv[1:]:
    d = json.load(open(p)); cv = d["cross_view_psnr"]["nerfel"][:3]
    print(f"| {p} | {d['iters']} | {d['val_psnr']:.2f} ({d['validation']['nerfel']['n_crops']}) | {d['train_psnr']:.2f} | "
          + " / ".join(f"{x:.2f}" for x in cv) + f" | {d['config']['seed']} |")
PYEOF
# goal 2 for one independent model (seed 1: neither its weights nor its codes are the shipped model's)
[ "$STAGE" = nodef ] && exit 0
ev $OUT/ev/seed1-nrf24-bp-def $H --method nerfels --model $OUT/seed1/model.pt --inversion-cache $OUT/inv-seed1 $BP
PYTHONPATH=$PWD "$PY" -m nerfels.cli compare $OUT/ev/seed1-nrf24-bp-def --baseline /work/runs9/base/H-pnp \
  --line 0.85 --overwrite --out $OUT/cmp/seed1-def-pnp
# the seeds' mean against §3.80's mean of all eight fine-tunes
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $SEEDRUNS --vs $FIVE $OTHERS | tail -3 | tee $OUT/vs8.txt
# holo-150's first 51 PnP solves, from the truth, each seed; the shipped model's run (session 15, 102 pairs) cut to them
[ "$STAGE" = no150 ] && exit 0
head -52 /work/runs9/pairs/holo-150-ok.csv > $OUT/pairs/holo-150-ok51.csv
H51="../shared/data/hololens-000 --pairs $OUT/pairs/holo-150-ok51.csv --features sift --match-cache /work/cache/hololens-000-sift
     --workers 1 --threads 1 --no-progress"
for s in $SEEDS; do
  ev $OUT/ev150/seed$s-nrf24-bp-gt $H51 --method nerfels --model $OUT/seed$s/model.pt --inversion-cache $OUT/inv-seed$s $BP $GT
done
mkdir -p $OUT/ev150/shipped-nrf24-bp-gt $OUT/ev150/pnp
on_pairs_of /work/runs15-saved/bstH/bH/h150-nrf24-bp-gt/results.json $OUT/ev150/seed0-nrf24-bp-gt/results.json \
  $OUT/ev150/shipped-nrf24-bp-gt/results.json
on_pairs_of /work/runs9/base/H150-pnp/results.json $OUT/ev150/seed0-nrf24-bp-gt/results.json $OUT/ev150/pnp/results.json
SEEDS150=$(for s in $SEEDS; do echo $OUT/ev150/seed$s-nrf24-bp-gt; done)
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $SEEDS150 --vs $OUT/ev150/pnp --json $OUT/mean150-seeds.json
PYTHONPATH=$PWD "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $SEEDS150 $OUT/ev150/shipped-nrf24-bp-gt \
  --vs $OUT/ev150/pnp --json $OUT/mean150-seeds-shipped.json

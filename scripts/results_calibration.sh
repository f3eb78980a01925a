#!/bin/bash
# docs/results.md §3.28: PnP, and the refinements under photo_weight=mean (the default), chi2 and
# chi2+terms (sandwich on HoloLens colour/planar), on HoloLens, redkitchen and the demo room.
# Usage: bash scripts/results_calibration.sh   (resumable: a complete run is skipped; OUT=runs/sw)
# Then: python scripts/calibration_report.py $OUT h|k|s; python scripts/calibration_passes.py RUN ...
# (§3.28's figures ran this from a frozen copy of the branch's nerfels/, one eval at a time.)
set -u
cd "$(dirname "$0")/.."
PY=${PYTHON:-python}
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
mkdir -p "${OUT:-runs/sw}"; O=$(cd "${OUT:-runs/sw}" && pwd)
D=${DATA:-../shared/data}
ev() { local out=$1; shift
  if [ -f "$out/results.json" ] && grep -q '"complete": true' "$out/results.json"; then return 0; fi
  echo "== $(date +%T) $out" >> $O/queue.log
  /usr/bin/time -f "$out %U user %S sys %e wall" -a -o $O/time.log nice -n 10 $PY -m nerfels.cli eval "$@" --out "$out" --workers 1 --threads 1 --no-progress > $out.log 2>&1 || echo "!! $out failed" >> $O/queue.log
}
H="$D/hololens-000 --pairs /work/runs6/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift"
HN="--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens"
ev $O/h-pnp $H --method pnp
for m in colour planar; do ev $O/h-$m-mean $H --method $m; ev $O/h-$m-chi2 $H --method $m --option photo_weight=chi2; done
ev $O/h-nerfels-mean $H $HN
ev $O/h-nerfels-chi2 $H $HN --option photo_weight=chi2
for m in colour planar; do ev $O/h-$m-terms $H --method $m --option photo_weight=chi2+terms; done
ev $O/h-nerfels-terms $H $HN --option photo_weight=chi2+terms
# redkitchen: the first 20 of §3.18's kitchen-250.csv
mkdir -p $O/pairs
if [ ! -f $O/pairs/kitchen-250.csv ]; then
  $PY -m nerfels.cli pairs $D/7scenes-redkitchen --stride 5 --seed 0 --overwrite --out $O/pairs/kitchen-all.csv
  $PY - $D/7scenes-redkitchen $O/pairs/kitchen-all.csv $O/pairs/kitchen-250.csv 60 <<'PYEOF'
import sys
import numpy as np
from nerfels.data.pairs import read_pairs_csv, write_pairs_csv
from nerfels.data.readers import open_sequence
first = set(open_sequence(sys.argv[1]).names[:250])
cand = [p for p in read_pairs_csv(sys.argv[2]) if p.ref in first and p.query in first]
idx = np.sort(np.random.default_rng(0).choice(len(cand), size=min(int(sys.argv[4]), len(cand)), replace=False))
write_pairs_csv(sys.argv[3], [cand[i] for i in idx])
PYEOF
  head -21 $O/pairs/kitchen-250.csv > $O/pairs/kitchen-20.csv
fi
K="$D/7scenes-redkitchen --pairs $O/pairs/kitchen-20.csv --features sift --match-cache /work/cache/7scenes-redkitchen-sift"
ev $O/k-pnp $K --method pnp
for m in colour planar; do for w in mean chi2 terms; do o=$w; [ $w = mean ] && o=""; [ $w = terms ] && o=chi2+terms; ev $O/k-$m-$w $K --method $m ${o:+--option photo_weight=$o}; done; done
# the demo room: §3.18's synth rows
R=$O/demo-room
[ -f $R/scene.json ] || nice -n 10 $PY -m nerfels.cli synth $R --seed 0 --frames 60 --width 320 --height 240 --workers 1 --quiet
[ -f $O/pairs/synth-100.csv ] || $PY -m nerfels.cli pairs $R --stride 1 --max-pairs 100 --seed 0 --out $O/pairs/synth-100.csv
[ -f $O/pairs/synth-20.csv ] || head -21 $O/pairs/synth-100.csv > $O/pairs/synth-20.csv
S="$R --pairs $O/pairs/synth-20.csv --features gt --keypoint-noise 8"
ev $O/s-pnp $S --method pnp
for m in colour planar; do for w in mean chi2 terms; do o=$w; [ $w = mean ] && o=""; [ $w = terms ] && o=chi2+terms; ev $O/s-$m-$w $S --method $m ${o:+--option photo_weight=$o}; done; done
for w in mean chi2 terms; do o=$w; [ $w = mean ] && o=""; [ $w = terms ] && o=chi2+terms; ev $O/h-simulated-$w $H --method simulated ${o:+--option photo_weight=$o}; done
KN="--method nerfels --model assets/models/7scenes-redkitchen/model.pt --inversion-cache $O/inv-kitchen"
SN="--method nerfels --model assets/demo/model.pt --option inversion_crop_size=32 --inversion-cache $O/inv-room"
for w in mean chi2 terms; do o=$w; [ $w = mean ] && o=""; [ $w = terms ] && o=chi2+terms; ev $O/s-nerfels-$w $S $SN ${o:+--option photo_weight=$o}; done
for w in mean chi2 terms; do o=$w; [ $w = mean ] && o=""; [ $w = terms ] && o=chi2+terms; ev $O/k-nerfels-$w $K $KN ${o:+--option photo_weight=$o}; done
for m in colour planar; do ev $O/h-$m-sandwich $H --method $m --option photo_weight=sandwich; done
echo "== $(date +%T) done" >> $O/queue.log

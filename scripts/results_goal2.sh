#!/bin/bash
# docs/results.md §3.35 (session 9): issue 20 goal 2 on the defaults, the calibration follow-ups and the guard.
# As run: O=runs/d9 (the PnP baselines h-pnp, k-pnp, s-pnp are links to /work/runs9/base/{H,K,S}-pnp, main 481812a),
# CODE=/work/frozen-defaults (git archive of main 481812a's nerfels/), /work/frozen-defaults-g (this branch, with JointConfig.guard);
# $O/weak-solved.csv: a copy of /work/wt-covnerf/runs/cn/weak-solved.csv (23 pairs of holo-150-first60.csv). C1 was stopped, Dt not run (§3.35).
# PHASES="A B G W Dsw S18 C1 Dt" bash scripts/results_goal2.sh; then python scripts/goal2_report.py runs/d9 h|k|s|s18|w [--guard chi2:12.59].
set -u
PY=/work/main/.venv/bin/python
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
O=${OUT:-/work/wt-defaults/runs/d9}
P=/work/runs9/pairs
ev() { local out=$1; shift
  if [ -f "$out/results.json" ] && grep -q '"complete": true' "$out/results.json"; then return 0; fi
  echo "== $(date +%T) $out ($CODE)" >> $O/queue.log
  (cd $CODE && PYTHONPATH=$CODE /usr/bin/time -f "$out %U user %S sys %e wall" -a -o $O/time.log nice -n 10 $PY -m nerfels.cli eval "$@" --out "$out" --workers 1 --threads 1 --no-progress --overwrite > $out.log 2>&1) || echo "!! $out failed" >> $O/queue.log
}
H="../shared/data/hololens-000 --pairs $P/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift"
K="../shared/data/7scenes-redkitchen --pairs $P/kitchen-20.csv --features sift --match-cache /work/cache/7scenes-redkitchen-sift"
S="/work/runs9/demo-room --pairs $P/synth-20.csv --features gt --keypoint-noise 8"
W="../shared/data/hololens-000 --pairs $O/weak-solved.csv --features sift --option features_resize_max=135 --option features_max_keypoints=64 --match-cache /work/cache/hololens-000-sift-weak"
HN="--model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens"
KN="--model assets/models/7scenes-redkitchen/model.pt --inversion-cache $O/inv-kitchen"
SN="--model assets/demo/model.pt --inversion-cache $O/inv-room"
for ph in $PHASES; do CODE=/work/frozen-defaults; case $ph in
A) for s in h s k; do S_=${s^^}; eval "A=\$$S_"; eval "N=\$${S_}N"
     for m in colour planar simulated direct dense; do ev $O/$s-$m-mean $A --method $m; done
     ev $O/$s-nerfels-mean $A --method nerfels $N; done ;;
B) for s in h s k; do S_=${s^^}; eval "A=\$$S_"; eval "N=\$${S_}N"
     for m in colour planar simulated; do ev $O/$s-$m-chi2 $A --method $m --option photo_weight=chi2; done
     ev $O/$s-nerfels-chi2 $A --method nerfels $N --option photo_weight=chi2; done ;;
G) CODE=/work/frozen-defaults-g
   ev $O/h-planar-guard $H --method planar --option guard=terms
   ev $O/s-planar-guard $S --method planar --option guard=terms ;;
W) ev $O/w-pnp $W --method pnp; ev $O/w-simulated-mean $W --method simulated
   ev $O/w-simulated-chi2 $W --method simulated --option photo_weight=chi2 ;;
Dsw) for s in h s k; do S_=${s^^}; eval "A=\$$S_"; eval "N=\$${S_}N"
       ev $O/$s-simulated-sandwich $A --method simulated --option photo_weight=sandwich
       ev $O/$s-nerfels-sandwich $A --method nerfels $N --option photo_weight=sandwich; done ;;
S18) S18="$S --option accept_max_ambiguity=2"; ev $O/s18-pnp $S18 --method pnp
     for m in planar simulated; do ev $O/s18-$m-mean $S18 --method $m; ev $O/s18-$m-chi2 $S18 --method $m --option photo_weight=chi2; done ;;
C1) ev $O/h-nerfels-paper $H --method nerfels $HN --option preset=paper ;;
Dt) for s in h s k; do S_=${s^^}; eval "A=\$$S_"; eval "N=\$${S_}N"
       ev $O/$s-simulated-terms $A --method simulated --option photo_weight=chi2+terms
       ev $O/$s-nerfels-terms $A --method nerfels $N --option photo_weight=chi2+terms; done ;;
esac; done
echo "== $(date +%T) done $PHASES" >> $O/queue.log

#!/usr/bin/env bash
# Reproduces docs/results.md §3.59 (session 14): issue 20's goal 4 (the weak-keypoint regime,
# `--option features_resize_max=135 --option features_max_keypoints=64`) with more Nerfels and more
# oracle patches (`--option n_select=N`, the paper's 6 by default) on the 51 pairs weak PnP solves of
# holo-150 (/work/runs9/pairs/weak150-solved.csv), beside §3.53's runs, re-run here (its saved runs
# are gone with the old machine).
#   OUT (runs/s14): the runs and the comparisons; INV: the shared weak-regime inversion cache.
#   PARTS ("1 2 3 4"): 1 PnP and `simulated` (defaults); 2 `nerfels` 24 with and without the
#     secant; 3 §3.53's `-sec` run (12) re-run; 4 `simulated` with 24 patches (the default `keypoints`
#     selection, which the weak regime's ~11 inliers cap at a median 7, and `strategy=coverage`, the
#     Nerfels' selection, which places up to 24; and with it 6 and 12); 5 `nerfels` 48 secant
#     (not run in §3.59: PARTS="5" runs it).
#   COMPARE=1: only the comparisons and the split (on the runs that are complete).
# The Nerfels' runs (parts 2, 3, 5) run on subsets of the 51 pairs, in stages: the quarter (every
# fourth row of the file from the first, 13 pairs), then the half (every other row, 26 pairs), both
# spread over the sequence (§3.53 found its first 23 pairs flatter the Nerfels). A later stage resumes
# the same --out (`nerfels eval` keeps the pairs it holds and runs the others), so a run's pairs are
# those of the last stage it finished. The secant runs with 24 and 48 Nerfels stop at the quarter
# (SEC24_STAGES), the plain 24 and the secant 12 at the half (STAGES; N12_STAGES could take the secant
# 12 on to all 51, where §3.53's medians would check it). The CPU of the shared 2 cores allowed no
# more (§3.59). PnP and `simulated` run on all 51; `nerfels compare` joins on the pairs both hold, and
# every run is also cut to the quarter and compared there; the split is read on both.
# Every eval: scripts/runs.sh's ev (one thread, nice -n 10, /usr/bin/time -v; a complete run is kept).
# Usage: bash scripts/results_nselweak.sh            (from the repository root)
set -euo pipefail
source "$(dirname "$0")/runs.sh"
OUT=${OUT:-runs/s14}; INV=${INV:-/work/cache/inv-hololens-weak}
PARTS=${PARTS:-"1 2 3 4"}; COMPARE=${COMPARE:-0}
Wk=$OUT/weak150; mkdir -p "$Wk"
W="../shared/data/hololens-000 --features sift --option features_resize_max=135 --option features_max_keypoints=64 --match-cache /work/cache/hololens-000-sift-weak --workers 1 --threads 1 --no-progress"
S="--pairs /work/runs9/pairs/weak150-solved.csv"
awk -F, 'NR == 1 || NR % 4 == 2' /work/runs9/pairs/weak150-solved.csv > $OUT/weak150-q.csv      # header + rows 1, 5, 9, ...
awk -F, 'NR == 1 || NR % 2 == 0' /work/runs9/pairs/weak150-solved.csv > $OUT/weak150-half.csv   # header + rows 1, 3, 5, ...
STAGES=${STAGES:-"$OUT/weak150-q.csv $OUT/weak150-half.csv"}; SEC24_STAGES=${SEC24_STAGES:-"$OUT/weak150-q.csv"}
N12_STAGES=${N12_STAGES:-"$STAGES"}   # + /work/runs9/pairs/weak150-solved.csv: all 51 (not run, §3.59)
# evp (a stage of the pairs) and cpus (its CPU over every stage) come from scripts/runs.sh
NM="--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache $INV --option strategy=coverage --option photo_weight=chi2"
SEC="--option lm_fd_schedule=0.004,0.001"   # §3.48's -sec: two secant LM stages over 4 then 1 mm, then the exact solve
has() { [[ " $PARTS " == *" $1 "* && $COMPARE == 0 ]]; }
if has 1; then
ev $Wk/pnp-solved $W $S --method pnp                       # must give §3.53's 1.065 deg / 4.49 cm
ev $Wk/simulated-kp $W $S --method simulated               # must give §3.53's -21.5% / -9.7%
fi
has 4 && ev $Wk/simulated-kp-n24 $W $S --method simulated --option n_select=24
for P in $SEC24_STAGES; do has 2 && evp $P $Wk/nerfels-cov-n24-chi2-sec $W $NM --option n_select=24 $SEC; done
# the oracle with the Nerfels' selection (coverage), on all 51
has 4 && ev $Wk/simulated-cov-n24 $W $S --method simulated --option strategy=coverage --option n_select=24
for P in $STAGES; do
  has 2 && evp $P $Wk/nerfels-cov-n24-chi2 $W $NM --option n_select=24
  has 3 && evp $P $Wk/nerfels-cov-n12-chi2-sec $W $NM --option n_select=12 $SEC   # §3.53's run
done
# the oracle with the coverage selection and 6 / 12 patches: is its gain with 24 the selection or the count?
has 4 && ev $Wk/simulated-cov-n6 $W $S --method simulated --option strategy=coverage
has 4 && ev $Wk/simulated-cov-n12 $W $S --method simulated --option strategy=coverage --option n_select=12
for P in $N12_STAGES; do has 3 && evp $P $Wk/nerfels-cov-n12-chi2-sec $W $NM --option n_select=12 $SEC; done   # all 51: §3.53's 0.871 / 3.77
for P in $SEC24_STAGES; do has 5 && evp $P $Wk/nerfels-cov-n48-chi2-sec $W $NM --option n_select=48 $SEC; done

# the comparisons, over the runs that are complete
done_() { local v=""; for r in "$@"; do grep -q '"complete": true' $Wk/$r/results.json 2>/dev/null && v="$v $Wk/$r"; done; echo $v; }
compare() { nice -n 10 env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite "$@" --bootstrap 2000 > /dev/null; }
RUNS="simulated-kp simulated-kp-n24 simulated-cov-n6 simulated-cov-n12 simulated-cov-n24 nerfels-cov-n12-chi2-sec nerfels-cov-n24-chi2-sec nerfels-cov-n24-chi2 nerfels-cov-n48-chi2-sec"
NER="nerfels-cov-n12-chi2-sec nerfels-cov-n24-chi2-sec nerfels-cov-n24-chi2 nerfels-cov-n48-chi2-sec"
compare $(done_ pnp-solved $RUNS) --baseline $Wk/pnp-solved --out $OUT/cmp-pnp
compare $(done_ simulated-kp $NER) --baseline $Wk/simulated-kp --line 1 --out $OUT/cmp-sim6
[ -n "$(done_ simulated-kp-n24)" ] && compare $(done_ simulated-kp-n24 $NER) --baseline $Wk/simulated-kp-n24 --line 1 --out $OUT/cmp-sim24
[ -n "$(done_ simulated-cov-n24)" ] && compare $(done_ simulated-cov-n24 $NER) --baseline $Wk/simulated-cov-n24 --line 1 --out $OUT/cmp-simcov24
compare $(done_ simulated-kp simulated-kp-n24 simulated-cov-n6 simulated-cov-n12 simulated-cov-n24) --baseline $Wk/simulated-kp --out $OUT/cmp-sim24-vs-sim6
[ -n "$(done_ simulated-cov-n6)" ] && compare $(done_ simulated-cov-n6 simulated-cov-n12 simulated-cov-n24) --baseline $Wk/simulated-cov-n6 --out $OUT/cmp-simcov-vs-cov6
[ -n "$(done_ nerfels-cov-n12-chi2-sec)" ] && compare $(done_ nerfels-cov-n12-chi2-sec nerfels-cov-n24-chi2-sec nerfels-cov-n24-chi2 nerfels-cov-n48-chi2-sec) \
  --baseline $Wk/nerfels-cov-n12-chi2-sec --out $OUT/cmp-vs-n12sec
[ -n "$(done_ nerfels-cov-n24-chi2)" ] && compare $(done_ nerfels-cov-n24-chi2 nerfels-cov-n24-chi2-sec) --baseline $Wk/nerfels-cov-n24-chi2 --out $OUT/cmp-n24-sec-vs-plain
# every run read on the quarter's 13 pairs (the pairs every run holds), and compared there
Qd=$OUT/q; for r in pnp-solved $RUNS; do grep -q '"complete": true' $Wk/$r/results.json 2>/dev/null && \
  PYTHONPATH=$PWD "$PY" scripts/invdepth_perpair.py --subset $Wk/$r/results.json $OUT/weak150-q.csv $Qd/$r/results.json > /dev/null; done
doneq() { local v=""; for r in "$@"; do [ -f $Qd/$r/results.json ] && v="$v $Qd/$r"; done; echo $v; }
compare $(doneq pnp-solved $RUNS) --baseline $Qd/pnp-solved --out $OUT/cmp-q-pnp
compare $(doneq simulated-kp $NER) --baseline $Qd/simulated-kp --line 1 --out $OUT/cmp-q-sim6
compare $(doneq simulated-kp-n24 $NER) --baseline $Qd/simulated-kp-n24 --line 1 --out $OUT/cmp-q-sim24
compare $(doneq simulated-cov-n24 $NER) --baseline $Qd/simulated-cov-n24 --line 1 --out $OUT/cmp-q-simcov24
compare $(doneq nerfels-cov-n12-chi2-sec nerfels-cov-n24-chi2-sec nerfels-cov-n24-chi2) --baseline $Qd/nerfels-cov-n12-chi2-sec --out $OUT/cmp-q-vs-n12sec
"$PY" scripts/nselweak_split.py $Wk/pnp-solved $(done_ $RUNS) > $OUT/split.txt
"$PY" scripts/nselweak_split.py $Wk/pnp-solved $(done_ $RUNS) --pairs $OUT/weak150-q.csv > $OUT/split-q.txt
for r in pnp-solved $RUNS; do ls $Wk/$r.time* > /dev/null 2>&1 && \
  echo "$r: $(cpus $Wk/$r) CPU s over $(grep -o '"ref"' $Wk/$r/results.json | wc -l) pairs"; done > $OUT/cpu.txt
echo "done: $OUT/cmp-*/table.md, $OUT/split.txt, $OUT/cpu.txt" >&2

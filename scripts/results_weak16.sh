#!/usr/bin/env bash
# Reproduces docs/results.md §3.72 (session 16): issue 20's weak-keypoint goal (§3.7's regime,
# `--option features_resize_max=135 --option features_max_keypoints=64`; goal 4 in §3.53 / §3.59,
# the issue's third goal) with session 9's brightness model and Student-t kernel ("bp":
# `--option brightness=patch --option robust_photo=student-t`), in the defaults (from PnP, the
# joint `fast` LM) on all 51 pairs weak PnP solves of holo-150 (/work/runs9/pairs/weak150-solved.csv).
#   OUT (runs/s16): the runs and the comparisons; INV: the shared weak-regime inversion cache;
#   S14: session 14's saved weak-regime runs (`pnp-solved`, `simulated-kp` = the goal's reference,
#     `simulated-cov-n24`, `nerfels-cov-n24-chi2`), linked in, read-only.
#   PARTS ("0 1 2 3 4"), in the brief's order:
#     0 the check: `simulated` (the defaults) re-run on the first 3 pairs, poses against S14's;
#     1 `nerfels` + bp, 6 Nerfels (the default `keypoints` selection), and 24 + bp
#       (`strategy=coverage n_select=24`, the Nerfels' selection of §3.59: `keypoints` in this
#       regime reaches a median 7), all 51;
#     2 `simulated` + bp (`keypoints`, 6) and 24 + bp with `strategy=coverage`, all 51;
#     3 the `nerfels` 24 + bp photometric only from the truth (GT: `--option preset=noise --option
#       reprojection=false --start gt`), all 51 (GT6=1 adds the 6);
#     4 the plain twin of the 24 (coverage, 24, no bp, the defaults' `photo_weight=mean`), all 51;
#     5 the 24 + bp with `photo_weight=chi2` (the weighting §3.48-§3.59 ran the weak regime's Nerfels
#       with: the twin of session 14's plain `nerfels-cov-n24-chi2`, 26 pairs), the GT run's 29 pairs;
#     6 the oracle's own minimum on the same centres: `simulated` 24 + bp coverage GT, and `simulated`
#       + bp (`keypoints`) GT, all 51;
#     7 the oracle 24 + bp GT continued from where its walks stopped (150 iterations more), 13 pairs.
#   COMPARE=1: only the comparisons (over the runs that are complete).
# Every eval: scripts/runs.sh's ev (one thread, nice -n 10, /usr/bin/time -v; a complete run is kept).
# Usage: bash scripts/results_weak16.sh            (from the repository root)
set -euo pipefail
source "$(dirname "$0")/runs.sh"
OUT=${OUT:-runs/s16}; INV=${INV:-/work/cache/inv-hololens-weak}; S14=${S14:-/work/runs14-saved/nselweak/s14/weak150}
PARTS=${PARTS:-"0 1 2 3 4 5 6 7"}; COMPARE=${COMPARE:-0}; GT6=${GT6:-0}
Wk=$OUT/weak150; mkdir -p "$Wk"
PAIRS=/work/runs9/pairs/weak150-solved.csv
W="../shared/data/hololens-000 --features sift --option features_resize_max=135 --option features_max_keypoints=64 --match-cache /work/cache/hololens-000-sift-weak --workers 1 --threads 1 --no-progress"
S="--pairs $PAIRS"
BP="--option brightness=patch --option robust_photo=student-t"
GT="--option preset=noise --option reprojection=false --start gt"
NM="--method nerfels --model assets/models/hololens-000/model.pt --inversion-cache $INV"
COV24="--option strategy=coverage --option n_select=24"
for r in pnp-solved simulated-kp simulated-cov-n24 nerfels-cov-n24-chi2; do ln -sfn "$S14/$r" "$Wk/s14-$r"; done
has() { [[ " $PARTS " == *" $1 "* && $COMPARE == 0 ]]; }

if has 0; then   # the check: today's main reproduces session 14's `simulated-kp` on the first 3 pairs
  head -4 $PAIRS > $OUT/weak150-first3.csv
  ev $Wk/check-simulated-kp-3 $W --pairs $OUT/weak150-first3.csv --method simulated
  "$PY" /work/notes/agree.py $Wk/check-simulated-kp-3 $Wk/s14-simulated-kp > $OUT/check-simulated-kp-3.txt
fi
has 1 && ev $Wk/nerfels-bp $W $S $NM $BP
has 1 && ev $Wk/nerfels-cov24-bp $W $S $NM $COV24 $BP
has 2 && ev $Wk/simulated-bp $W $S --method simulated $BP
has 2 && ev $Wk/simulated-cov24-bp $W $S --method simulated $COV24 $BP
# the GT run (~28 CPU s a pair) in two stages, so that a cut leaves pairs spread over the sequence
# (§3.53: the file's first pairs flatter the Nerfels): the first 6 rows (an earlier start, stopped
# there; its CPU in nerfels-cov24-bp-gt.time.first6) and every other row (29 pairs), then all 51,
# with parts 6 and 5 between the stages
awk -F, 'NR <= 7 || NR % 2 == 0' $PAIRS > $OUT/weak150-half6.csv   # header + rows 1-6 + rows 7, 9, 11, ...
has 3 && evp $OUT/weak150-half6.csv $Wk/nerfels-cov24-bp-gt $W $NM $COV24 $BP $GT
has 6 && ev $Wk/simulated-cov24-bp-gt $W $S --method simulated $COV24 $BP $GT
has 6 && ev $Wk/simulated-bp-gt $W $S --method simulated $BP $GT
# chi2's refinement costs ~5x the defaults' (a second calibrated solve where the first ends): on the
# GT run's first stage's 29 pairs only (its first start, on the whole file, stopped after 3 pairs)
has 5 && evp $OUT/weak150-half6.csv $Wk/nerfels-cov24-bp-chi2 $W $NM $COV24 $BP --option photo_weight=chi2
has 3 && evp $PAIRS $Wk/nerfels-cov24-bp-gt $W $NM $COV24 $BP $GT
# the oracle's GT walks mostly stop at the 50-iteration cap (40 of 51 with 24 patches): continued from
# where they stopped, 150 iterations more, on the quarter (every fourth row, 13 pairs)
awk -F, 'NR == 1 || NR % 4 == 2' $PAIRS > $OUT/weak150-q.csv   # header + rows 1, 5, 9, ...
has 7 && ev $Wk/simulated-cov24-bp-gt-more --pairs $OUT/weak150-q.csv $W --method simulated $COV24 $BP \
  --option preset=noise --option reprojection=false --option iters=150 --start $Wk/simulated-cov24-bp-gt/results.json
has 4 && ev $Wk/nerfels-cov24 $W $S $NM $COV24
has 3 && [ "$GT6" = 1 ] && ev $Wk/nerfels-bp-gt $W $S $NM $BP $GT

# the comparisons, over the runs that are complete
done_() { local v=""; for r in "$@"; do grep -q '"complete": true' $Wk/$r/results.json 2>/dev/null && v="$v $Wk/$r"; done; echo $v; }
compare() { nice -n 10 env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare --overwrite "$@" --bootstrap 2000 > /dev/null; }
NER="nerfels-bp nerfels-cov24-bp nerfels-cov24 nerfels-cov24-bp-chi2"
# against PnP: the goal's −19% / −12% (and the reference's −21.5% / −9.7% on these 51)
compare $(done_ s14-pnp-solved s14-simulated-kp simulated-bp simulated-cov24-bp s14-simulated-cov-n24 $NER nerfels-cov24-bp-gt nerfels-bp-gt simulated-cov24-bp-gt simulated-bp-gt) \
  --baseline $Wk/s14-pnp-solved --out $OUT/cmp-pnp
# the goal, pair by pair: each `nerfels` against the reference `simulated` (defaults, 6 `keypoints`)
compare $(done_ s14-simulated-kp $NER) --baseline $Wk/s14-simulated-kp --line 1 --out $OUT/cmp-sim
# against `simulated` with the same options (bp) and the same selection
[ -n "$(done_ simulated-bp)" ] && compare $(done_ simulated-bp nerfels-bp nerfels-cov24-bp) --baseline $Wk/simulated-bp --line 1 --out $OUT/cmp-simbp
[ -n "$(done_ simulated-cov24-bp)" ] && compare $(done_ simulated-cov24-bp nerfels-cov24-bp nerfels-cov24-bp-chi2) --baseline $Wk/simulated-cov24-bp --line 1 --out $OUT/cmp-simcov24bp
# what bp does to each renderer: against its plain twin
[ -n "$(done_ simulated-bp)" ] && compare $(done_ s14-simulated-kp simulated-bp) --baseline $Wk/s14-simulated-kp --out $OUT/cmp-simbp-vs-plain
[ -n "$(done_ simulated-cov24-bp)" ] && compare $(done_ s14-simulated-cov-n24 simulated-cov24-bp) --baseline $Wk/s14-simulated-cov-n24 --out $OUT/cmp-simcov24bp-vs-plain
[ -n "$(done_ nerfels-cov24)" ] && compare $(done_ nerfels-cov24 nerfels-cov24-bp) --baseline $Wk/nerfels-cov24 --out $OUT/cmp-nrf24bp-vs-plain
[ -n "$(done_ nerfels-cov24-bp-chi2)" ] && compare $(done_ s14-nerfels-cov-n24-chi2 nerfels-cov24-bp-chi2) --baseline $Wk/s14-nerfels-cov-n24-chi2 --out $OUT/cmp-nrf24bpchi2-vs-s14chi2
[ -n "$(done_ nerfels-cov24-bp-chi2)" ] && compare $(done_ nerfels-cov24-bp nerfels-cov24-bp-chi2) --baseline $Wk/nerfels-cov24-bp --out $OUT/cmp-nrf24bpchi2-vs-mean
[ -n "$(done_ simulated-cov24-bp-gt-more)" ] && compare $(done_ s14-pnp-solved simulated-cov24-bp-gt simulated-cov24-bp-gt-more) --baseline $Wk/s14-pnp-solved --out $OUT/cmp-gt-more
# the two minima on the same centres, from the truth: the Nerfels' against the oracle's
[ -n "$(done_ nerfels-cov24-bp-gt)" ] && [ -n "$(done_ simulated-cov24-bp-gt)" ] && compare $(done_ simulated-cov24-bp-gt nerfels-cov24-bp-gt) --baseline $Wk/simulated-cov24-bp-gt --out $OUT/cmp-gt-nrf-vs-sim
[ -n "$(done_ nerfels-bp nerfels-cov24-bp)" ] && compare $(done_ nerfels-bp nerfels-cov24-bp) --baseline $Wk/nerfels-bp --out $OUT/cmp-nrf24bp-vs-nrf6bp
# the split of §3.53 / §3.59: nearer than PnP where PnP errs more / less than the Nerfels' minimum's offset
"$PY" scripts/nselweak_split.py $Wk/s14-pnp-solved $(done_ s14-simulated-kp simulated-bp s14-simulated-cov-n24 simulated-cov24-bp $NER) > $OUT/split.txt
# the same split at this run's own GT minimum (the median drift from the truth of the GT run)
for r in nerfels-cov24-bp-gt nerfels-bp-gt; do [ -n "$(done_ $r)" ] || continue
  cut=$("$PY" - $Wk/$r/results.json <<'EOF'
import json, sys, statistics as st
ok = [p for p in json.load(open(sys.argv[1]))["pairs"] if p["status"] == "ok"]
print(f"--cut-r {st.median(p['r_err_deg'] for p in ok):.4f} --cut-t {st.median(p['t_err_m'] for p in ok):.5f}")
EOF
)
  "$PY" scripts/nselweak_split.py $Wk/s14-pnp-solved $(done_ s14-simulated-kp simulated-bp $NER) $cut > $OUT/split-at-$r.txt
  # and per pair: PnP's error against that pair's own photometric minimum's (its drift from the truth)
  "$PY" scripts/nselweak_split.py $Wk/s14-pnp-solved $(done_ s14-simulated-kp simulated-bp simulated-cov24-bp $NER) --cut-run $Wk/$r > $OUT/split-perpair-$r.txt
done
# how far each default end lies from the photometric minimum reached from the truth (one minimum?)
for pr in "nerfels-cov24-bp nerfels-cov24-bp-gt" "nerfels-cov24-bp-chi2 nerfels-cov24-bp-gt" "simulated-cov24-bp simulated-cov24-bp-gt" "simulated-bp simulated-bp-gt" "simulated-cov24-bp-gt simulated-cov24-bp-gt-more"; do
  set -- $pr; [ -n "$(done_ $1)" ] && [ -n "$(done_ $2)" ] && "$PY" /work/notes/agree.py $Wk/s14-pnp-solved $Wk/$1 $Wk/$2
done > $OUT/agree.txt
for r in $(ls $Wk | grep -v '\.' | grep -v '^s14-'); do ls $Wk/$r.time* > /dev/null 2>&1 && \
  echo "$r: $(cpus $Wk/$r) CPU s over $(grep -o '"ref"' $Wk/$r/results.json | wc -l) pairs"; done > $OUT/cpu.txt
echo "done: $OUT/cmp-*/table.md, $OUT/split*.txt, $OUT/cpu.txt" >&2

#!/usr/bin/env bash
# docs/results.md §3.84: training crops placed by a corrected truth (cause (a) of the shared drift).
# HoloLens models trained FROM SCRATCH with seeds19's exact command (seed 0, 4746 steps, one thread,
# --report-minutes 4), each with one change, against seeds19's seed 0 (the same-seed control):
#   fp   frame poses learnt from step 0 (--frame-pose-lr 1e-4 --frame-pose-warmup 500);
#   rc   the mined set's crops cut again at fp's learnt frame poses (nerfels mine --poses --replace-crops);
#   mf   the same at §3.38's per-frame fit from the SIFT matches of holo-150's PnP solves (130 frames).
# Each on holo-22 from the truth (24 Nerfels + bp, its own inversion cache), pair by pair against seed 0
# and against PnP, its render (model.json), how far its poses moved, their agreement with §3.38's fit,
# and the N-cornered hat (§3.73) on holo-22 with the seeds' ends as extras.  Resumable; OUT=runs/c20.
#
#   bash scripts/results_crops20.sh                         # everything, in order
#   PARTS="check train ev cmp" bash scripts/results_crops20.sh
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/c20}
PARTS=${PARTS:-check train ev cmp truth vstruth hatdata hat render table}
ARMS=${ARMS:-fp rc mf}
HOLO=../shared/data/hololens-000
MINED=/work/runs18/tex/holo.mined.npz
S19=/work/runs19-saved/seeds19/s19
SEED0=$S19/ev/seed0-nrf24-bp-gt
PNP=/work/runs9/base/H-pnp
ORACLE=/work/runs15-saved/bstH/bH/sim24-bp-gt
H="$HOLO --pairs /work/runs9/pairs/holo-22.csv --features sift --match-cache /work/cache/hololens-000-sift
   --workers 1 --threads 1 --no-progress"
BP="--option n_select=24 --option brightness=patch --option robust_photo=student-t"
GT="--option preset=noise --option reprojection=false --start gt"
NP="nice -n 10 env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD"
mkdir -p "$OUT/pairs" "$OUT/cmp" "$OUT/ev"
has() { [[ " $PARTS " == *" $1 "* ]]; }

# seeds19's command (§3.82) with the arm's extra flags: train ARM MINED FLAGS...
train() {
  local arm=$1 mined=$2; shift 2
  local d=$OUT/$arm
  [ -f "$d/model.json" ] && { echo "have $d/model.pt"; return; }
  mkdir -p "$d"
  echo "$(date -u +%T) train $arm"
  timed "$d" train "$PY" -m nerfels.cli train $HOLO --mined "$mined" --out "$d/model.pt" \
    --preset textured --iters 4746 --report-minutes 4 --seed 0 --threads 1 --quiet --overwrite "$@" \
    > "$d/train.log" 2>&1
}

if has check; then
  # today's code against seeds19's saved seed-0 run: its first 3 pairs (a copy of its inversion cache)
  head -4 /work/runs9/pairs/holo-22.csv > "$OUT/pairs/holo-22-first3.csv"
  [ -d "$OUT/inv-seed0-copy" ] || cp -r $S19/inv-seed0 "$OUT/inv-seed0-copy"
  ev $OUT/check/seed0-first3 $H --pairs "$OUT/pairs/holo-22-first3.csv" --method nerfels \
    --model $S19/seed0/model.pt --inversion-cache $OUT/inv-seed0-copy $BP $GT
  samepose $OUT/check/seed0-first3 $SEED0
fi

if has train; then
  # arm 1: the frame poses learnt from scratch (the rate: §3.84's "Runs")
  train fp $MINED --frame-pose-lr 1e-4 --frame-pose-warmup 500
  # arm 2: fp's learnt poses as a pose file, the crops cut again there, the same training
  [ -f "$OUT/fp-poses.txt" ] || $NP "$PY" scripts/crops20_poses.py $OUT/fp/model.pt $HOLO $MINED --out $OUT/fp-poses.txt
  $NP "$PY" -m nerfels.cli mine $HOLO --out $OUT/rc-mined --poses $OUT/fp-poses.txt --replace-crops $MINED --quiet
  train rc $OUT/rc-mined.npz
  # arm 2b: §3.38's per-frame fit from the matches of holo-150's 102 PnP solves (130 of the 187 frames; the
  # others keep the file pose), mean removed; the crops cut again there, the same training.  (A chain of pairs
  # covering every frame, scripts/crops20_chain.py + gt_floor.py collect, was not run: time.)
  [ -f "$OUT/mf-poses.txt" ] || { mkdir -p $OUT/fit; $NP "$PY" scripts/crops20_fit.py $HOLO \
    /work/runs18-saved/pose18/p18/H150-data.npz --out $OUT/mf-poses.txt --json $OUT/fit/fit.json; }
  $NP "$PY" -m nerfels.cli mine $HOLO --out $OUT/mf-mined --poses $OUT/mf-poses.txt --replace-crops $MINED --quiet
  train mf $OUT/mf-mined.npz
fi

if has ev; then
  for arm in $ARMS; do
    [ -f "$OUT/$arm/model.json" ] || continue
    ev $OUT/ev/$arm-nrf24-bp-gt $H --method nerfels --model $OUT/$arm/model.pt --inversion-cache $OUT/inv-$arm $BP $GT
  done
fi

if has cmp; then
  for arm in $ARMS; do
    r=$OUT/ev/$arm-nrf24-bp-gt
    grep -q '"complete": true' $r/results.json 2>/dev/null || continue
    $NP "$PY" -m nerfels.cli compare $r --baseline $SEED0 --overwrite --out $OUT/cmp/$arm-seed0 | tail -4
    $NP "$PY" -m nerfels.cli compare $r --baseline $PNP --line 0.75 --overwrite --out $OUT/cmp/$arm-pnp | tail -4
    $NP "$PY" /work/notes/agree.py $r $SEED0
  done
  $NP "$PY" -m nerfels.cli compare $SEED0 --baseline $PNP --line 0.75 --overwrite --out $OUT/cmp/seed0-pnp | tail -4
fi

if has truth; then
  # the learnt frame poses against §3.38's fit (holo-150's matches, as §3.77) and against the chain's fit
  T17=/work/runs17-saved/truth17
  for arm in fp; do
    $NP "$PY" scripts/frame_pose_truth.py $OUT/$arm/model.pt $T17/s17/holo150ok/truth.json \
      --pnp /work/runs9/base/H150-pnp/results.json --matches /work/runs18-saved/pose18/p18/H150-data.npz \
      --json $OUT/truth-$arm-h150.json
  done
  $NP "$PY" scripts/crops20_agree.py $OUT/fp/model.pt $OUT/fit/fit.json | tee $OUT/agree-fp-mf.txt
  # and against §3.77's fine-tune and its replicate (another lineage: does a part repeat?)
  for m in /work/runs18-saved/pose18/p18/pose/model.pt /work/runs18-saved/pose18/p18/rep/t1/model.pt; do
    $NP "$PY" scripts/crops20_agree.py $OUT/fp/model.pt $m | sed -n 1p
  done | tee $OUT/agree-fp-pose18.txt
fi

if has vstruth; then
  # every end against the file truth and against each corrected truth, on the pairs whose two frames it corrects
  R="$PNP $ORACLE $SEED0 $(for a in $ARMS; do echo $OUT/ev/$a-nrf24-bp-gt; done)"
  $NP "$PY" -c "
import json; from nerfels.train.frame_poses import read_frame_poses
fc = read_frame_poses('$OUT/fp/model.pt')
json.dump({'xi': {n: fc.twist[i].tolist() for i, n in enumerate(fc.frame_names) if fc.observed[i]}}, open('$OUT/fit/fp-frames.json', 'w'))"
  $NP "$PY" scripts/crops20_vs_truth.py $HOLO $OUT/mf-poses.txt $OUT/fit/fit.json $R --json $OUT/vs-mf-truth.json
  $NP "$PY" scripts/crops20_vs_truth.py $HOLO $OUT/fp-poses.txt $OUT/fit/fp-frames.json $R --json $OUT/vs-fp-truth.json
fi

if has hatdata; then
  # the N-cornered hat's inputs (§3.73) on holo-22: SIFT and ALIKED + LightGlue collects of its pairs
  mkdir -p $OUT/hat
  [ -f $OUT/hat/H22-sift-data.npz ] || timed $OUT/hat sift "$PY" scripts/gt_floor.py collect $HOLO \
    /work/runs9/pairs/holo-22.csv $OUT/hat/H22-sift-data.npz --match-cache /work/cache/hololens-000-sift > $OUT/hat/sift.log 2>&1
  [ -d $OUT/hat/cache-al ] || cp -r /work/runs17-saved/hat17/h17/cache/hololens-000-aliked+lightglue $OUT/hat/cache-al
  [ -f $OUT/hat/H22-al-data.npz ] || timed $OUT/hat al "$PY" scripts/gt_floor.py collect $HOLO \
    /work/runs9/pairs/holo-22.csv $OUT/hat/H22-al-data.npz --features aliked+lightglue --match-cache $OUT/hat/cache-al \
    > $OUT/hat/al.log 2>&1
fi

if has hat; then
  # the hat: the base T, P, E_aliked, E_sift, P_aliked; the oracle, seed 0 and each arm from the truth added alone
  RUNS=(--run P=$PNP/results.json --run O_gt=$ORACLE/results.json --run N_s0=$SEED0/results.json)
  EXTRA=O_gt,N_s0
  SHARED=(--shared O_gt~T --shared O_gt~P --shared O_gt~P_aliked --shared N_s0~T --shared N_s0~P --shared N_s0~P_aliked)
  for arm in $ARMS; do
    r=$OUT/ev/$arm-nrf24-bp-gt
    grep -q '"complete": true' $r/results.json 2>/dev/null || continue
    RUNS+=(--run N_$arm=$r/results.json); EXTRA=$EXTRA,N_$arm
    SHARED+=(--shared N_$arm~T --shared N_$arm~P --shared N_$arm~P_aliked)
  done
  $NP /usr/bin/time -v -o $OUT/hat/h22.time "$PY" scripts/cornered_hat.py $HOLO /work/runs9/pairs/holo-22.csv "${RUNS[@]}" \
    --depth-free aliked=$OUT/hat/H22-al-data.npz --depth-free sift=$OUT/hat/H22-sift-data.npz \
    --pnp-of aliked=$OUT/hat/H22-al-data.npz \
    --base T,P,E_aliked,E_sift,P_aliked --shared P~E_sift --shared P~P_aliked --shared E_aliked~P_aliked \
    --extra $EXTRA "${SHARED[@]}" --draws 300 --label h22 --out $OUT/hat/h22.json --png $OUT/hat/h22.png > $OUT/hat/h22.log 2>&1
  $NP "$PY" scripts/cornered_hat.py --table $OUT/hat/h22.json > $OUT/hat/h22.md
  tail -20 $OUT/hat/h22.md
fi

if has render; then
  # every model scored on the same crops (scripts/pose18_render.py; 512 held-out crops, no cross-view): the
  # re-cut arms on the mined set's own crops at the file poses (seed 0's and fp's are their model.json's: the
  # same 512 rows, every one scored), and seed 0 on each re-cut set's crops at its corrected poses
  R="$(for a in rc mf; do [ -f $OUT/$a/model.json ] && echo $OUT/$a/model.pt; done)"
  [ -f $OUT/render-file.json ] || $NP "$PY" scripts/pose18_render.py $MINED $R --cross-view 0 --json $OUT/render-file.json
  # seed 0 on each re-cut set, with the cross-view PSNR (12 pairs a bin; the arm's own is in its model.json,
  # scored on the same crops and pairs: its reports were not cut)
  for a in rc mf; do
    [ -f $OUT/$a/model.json ] && { [ -f $OUT/render-$a.json ] || $NP "$PY" scripts/pose18_render.py $OUT/$a-mined.npz \
      $S19/seed0/model.pt --cross-view 12 --json $OUT/render-$a.json; }
  done
fi

if has table; then
  # the models' render (model.json): val PSNR on the 512 held-out crops, train PSNR, cross-view PSNR
  "$PY" - $S19/seed0/model.json $(for a in $ARMS; do [ -f $OUT/$a/model.json ] && echo $OUT/$a/model.json; done) <<'PYEOF'
import json, sys
print("| model | val PSNR (masked, crops) | at the corrected poses | train PSNR | cross-view 0-5 / 5-10 / 10-20 deg | reports scored |")
print("|---|---|---|---|---|---|")
for p in sys.argv[1:]:
    d = json.load(open(p)); cv = d["cross_view_psnr"]["nerfel"][:3]
    corr = d.get("val_psnr_corrected")
    print(f"| {p} | {d['val_psnr']:.3f} ({d['validation']['nerfel']['n_crops']}) | "
          + (f"{corr:.3f}" if corr is not None else "–") + f" | {d['train_psnr']:.3f} | "
          + " / ".join(f"{x:.2f}" for x in cv) + f" | {d['reports'].get('capped') or 'all'} |")
PYEOF
  for r in $SEED0 $(for a in $ARMS; do echo $OUT/ev/$a-nrf24-bp-gt; done); do
    [ -f $r/results.json ] && "$PY" /work/notes/med.py $r
  done
fi

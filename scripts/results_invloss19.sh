#!/usr/bin/env bash
# docs/results.md §3.81 (session 19, helper invloss19): the inversion's geometry. The pose solve's Nerfels are
# inverted from one reference crop (`depth-lean`: 4 steps of 256 rays, depth weight 0.5), and their surface sits
# ~3 cm off the reference depth (§3.78 table 3). Heavier depth terms in the inversion's loss
# (`--option inversion_depth_weight=W`, the spread term `--option inversion_depth_spread=S`), more steps
# (`inversion_iters`), the code's rate (`inversion_lr_code`), the mean-code start (`inversion_code_init`).
#   PARTS (default "grid check gt def h150 report"; resumable: a finished step is kept):
#     cgrid  table 1's variants CGRID on the control only (cut for time);
#     grid   table 1: scripts/invloss19.py on 64 fixed held-out crops (density18's subset) of the HoloLens mined
#            set, the shipped model and the control (/work/runs18/tex/ctrl), every variant below (the offset
#            |E t - z*|, E|t - z*|, sd, alpha, the reference-view PSNR, the cross-view PSNR 12 pairs a bin);
#     check  the saved default runs' first 3 holo-22 pairs on this tree with the shared warm inversion caches
#            (the shipped model: session 15's nrf24-bp-gt, /work/cache/inv-hololens; the control: session 18's
#            /work/runs18/ctrl/holo22-nrf24-bp-gt, /work/cache/inv-ctrl18): the same poses, every Nerfel reused;
#     gt     holo-22, 24 + bp from the truth (goal 1), each VARIANTS entry on the shipped model and the control,
#            a fresh inversion cache per variant (runs/i19/inv-VARIANT, both models in it: the key names the model);
#     def    the defaults from PnP (goal 2) with DEFVAR on the shipped model;
#     more   MOREVAR on §3.80's other fine-tunes (MORE, e.g. "it9000 it8000": /work/runs18/tex/NAME/model.pt),
#            each after a check of its saved default run's first 3 pairs (/work/runs18/ens/NAME-nrf24-bp-gt with
#            /work/cache/inv-NAME-18): a treatment judged on more than two models;
#     h150   holo-150's PnP solves (the first H150N of holo-150-ok.csv), 24 + bp from the truth, H150VAR on the
#            shipped model (the default's run: session 15's h150-nrf24-bp-gt, cut to the same pairs);
#     report the comparisons (runs/i19/cmp-*), medians, where the ends lie.
# Every eval through scripts/runs.sh's ev (one worker, one thread, nice -n 10, /usr/bin/time -v).
#   bash scripts/results_invloss19.sh [PART ...]     (session 19: VARIANTS=w2s1 DEFVAR=w2s1 MORE="it9000 it8000";
#   cgrid and more were run; h150 was not: no gain on both models)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/i19}
VARIANTS=${VARIANTS:-w2s1}
DEFVAR=${DEFVAR:-w2s1}
H150VAR=${H150VAR:-w2s1}
H150N=${H150N:-51}
MORE=${MORE:-it9000 it8000}
MOREVAR=${MOREVAR:-w2s1}
CGRID=${CGRID:-lean depth w2 s1 w2s1 w2it16 w8 s4 it16 w2s1lc2 w2s1mean}
WHAT=${*:-grid check gt def more report}
has() { [[ " $WHAT " == *" $1 "* ]]; }
P=/work/runs9/pairs; B=/work/runs9/base; S15H=/work/runs15-saved/bstH/bH
C18=/work/runs18/ctrl; CTRL=/work/runs18/tex/ctrl/model.pt; SHIPPED=assets/models/hololens-000/model.pt
BP="--option brightness=patch --option robust_photo=student-t"
GT="--option preset=noise --option reprojection=false --start gt"
HD="../shared/data/hololens-000 --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress"
HN="--method nerfels --option n_select=24 $BP"
mkdir -p "$OUT/pairs"
head -4 $P/holo-22.csv > "$OUT/pairs/holo22-first3.csv"
head -$((H150N + 1)) $P/holo-150-ok.csv > "$OUT/pairs/h150-n.csv"

# the variants: NAME -> the --option flags that make it (depth-lean is the textured default)
declare -A VOPT=(
  [w2]="--option inversion_depth_weight=2"
  [w2s1]="--option inversion_depth_weight=2 --option inversion_depth_spread=1"
  [s1]="--option inversion_depth_spread=1"
  [w2it16]="--option inversion_depth_weight=2 --option inversion_iters=16"
)
# the same variants as scripts/invloss19.py specs (table 1)
GRID="lean=depth-lean depth=depth w2=depth-lean:depth_weight=2 w8=depth-lean:depth_weight=8
  s1=depth-lean:depth_spread_weight=1 w2s1=depth-lean:depth_weight=2,depth_spread_weight=1
  w8s1=depth-lean:depth_weight=8,depth_spread_weight=1 s4=depth-lean:depth_spread_weight=4
  it16=depth-lean:iters=16 w2it16=depth-lean:depth_weight=2,iters=16 w8it16=depth-lean:depth_weight=8,iters=16
  s1it16=depth-lean:depth_spread_weight=1,iters=16 w2s1it16=depth-lean:depth_weight=2,depth_spread_weight=1,iters=16
  s1lc2=depth-lean:depth_spread_weight=1,lr_code=0.2 s1mean=depth-lean:depth_spread_weight=1,code_init=mean
  w2s1lc2=depth-lean:depth_weight=2,depth_spread_weight=1,lr_code=0.2
  w2s1mean=depth-lean:depth_weight=2,depth_spread_weight=1,code_init=mean"

if has grid; then
  V=""; for spec in $GRID; do V="$V --variant $spec"; done
  # resumable: invloss19.py keeps what grid.json already holds for the same config
  timed "$OUT" grid "$PY" scripts/invloss19.py /work/runs18/tex/holo.mined.npz shipped=$SHIPPED control=$CTRL $V \
    --inverted 64 --cross-view 12 --out "$OUT/grid.json" > "$OUT/grid.md"
  cat "$OUT/grid.md"
fi

if has cgrid; then
  V=""; for spec in $GRID; do [[ " $CGRID " == *" ${spec%%=*} "* ]] && V="$V --variant $spec"; done
  timed "$OUT" cgrid "$PY" scripts/invloss19.py /work/runs18/tex/holo.mined.npz control=$CTRL $V \
    --inverted 64 --cross-view 12 --out "$OUT/grid.json" > "$OUT/cgrid.md"
  cat "$OUT/cgrid.md"
fi

if has check; then
  ev "$OUT/check-shipped-3" $HD --pairs "$OUT/pairs/holo22-first3.csv" $HN $GT --model $SHIPPED \
    --inversion-cache /work/cache/inv-hololens
  ev "$OUT/check-control-3" $HD --pairs "$OUT/pairs/holo22-first3.csv" $HN $GT --model $CTRL \
    --inversion-cache /work/cache/inv-ctrl18
  { samepose "$OUT/check-shipped-3" $S15H/nrf24-bp-gt; samepose "$OUT/check-control-3" $C18/holo22-nrf24-bp-gt; } \
    > "$OUT/check.txt"
  cat "$OUT/check.txt"
fi
if has gt; then
  for v in $VARIANTS; do
    ev "$OUT/shipped-$v-gt" $HD --pairs $P/holo-22.csv $HN $GT ${VOPT[$v]} --model $SHIPPED --inversion-cache "$OUT/inv-$v"
    ev "$OUT/control-$v-gt" $HD --pairs $P/holo-22.csv $HN $GT ${VOPT[$v]} --model $CTRL --inversion-cache "$OUT/inv-$v"
  done
fi
has def && ev "$OUT/shipped-$DEFVAR-def" $HD --pairs $P/holo-22.csv $HN ${VOPT[$DEFVAR]} --model $SHIPPED \
  --inversion-cache "$OUT/inv-$DEFVAR"
if has more; then
  for m in $MORE; do
    ev "$OUT/check-$m-3" $HD --pairs "$OUT/pairs/holo22-first3.csv" $HN $GT --model /work/runs18/tex/$m/model.pt \
      --inversion-cache /work/cache/inv-$m-18
    samepose "$OUT/check-$m-3" /work/runs18/ens/$m-nrf24-bp-gt > "$OUT/check-$m.txt"; cat "$OUT/check-$m.txt"
    ev "$OUT/$m-$MOREVAR-gt" $HD --pairs $P/holo-22.csv $HN $GT ${VOPT[$MOREVAR]} --model /work/runs18/tex/$m/model.pt \
      --inversion-cache "$OUT/inv-$MOREVAR"
  done
fi
has h150 && ev "$OUT/h150-$H150VAR-gt" $HD --pairs "$OUT/pairs/h150-n.csv" $HN $GT ${VOPT[$H150VAR]} --model $SHIPPED \
  --inversion-cache "$OUT/inv-$H150VAR"

if has report; then
  done_() { local v=""; for r in "$@"; do grep -q '"complete": true' "$r/results.json" 2>/dev/null && v="$v $r"; done; echo $v; }
  cmp_() { nice -n 10 env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare "$@" --bootstrap 2000 --overwrite > /dev/null; }
  SG=$S15H/nrf24-bp-gt; CG=$C18/holo22-nrf24-bp-gt; SD=$S15H/nrf24-bp-def
  {
    for v in $VARIANTS; do
      s=$(done_ $OUT/shipped-$v-gt); c=$(done_ $OUT/control-$v-gt)
      [[ -n "$s" ]] && cmp_ $s --baseline $SG --line 0.75 --out $OUT/cmp-shipped-$v-gt
      [[ -n "$c" ]] && cmp_ $c --baseline $CG --line 0.75 --out $OUT/cmp-control-$v-gt
      [[ -n "$s$c" ]] && cmp_ $SG $CG $s $c --baseline $B/H-pnp --line 0.75 --out $OUT/cmp-$v-gt-pnp
      [[ -n "$s" && -n "$c" ]] && { "$PY" /work/notes/agree.py $SG $s; "$PY" /work/notes/agree.py $CG $c
        "$PY" /work/notes/agree.py $s $c; "$PY" /work/notes/agree.py $SG $CG; }
    done
    for m in $MORE; do
      x=$(done_ $OUT/$m-$MOREVAR-gt)
      [[ -n "$x" ]] && { cmp_ $x --baseline /work/runs18/ens/$m-nrf24-bp-gt --line 0.75 --out $OUT/cmp-$m-$MOREVAR-gt
        "$PY" /work/notes/agree.py /work/runs18/ens/$m-nrf24-bp-gt $x; }
    done
    d=$(done_ $OUT/shipped-$DEFVAR-def)
    if [[ -n "$d" ]]; then
      cmp_ $d --baseline $SD --line 0.85 --out $OUT/cmp-shipped-$DEFVAR-def
      cmp_ $SD $d --baseline $B/H-pnp --line 0.85 --out $OUT/cmp-$DEFVAR-def-pnp
      "$PY" /work/notes/agree.py $SD $d
    fi
    h=$(done_ $OUT/h150-$H150VAR-gt)
    if [[ -n "$h" ]]; then
      on_pairs_of $S15H/h150-nrf24-bp-gt/results.json $h/results.json $OUT/on150/default-gt/results.json
      on_pairs_of $B/H150-pnp/results.json $h/results.json $OUT/on150/pnp/results.json
      cmp_ $h --baseline $OUT/on150/default-gt --line 0.75 --out $OUT/cmp-h150-$H150VAR
      cmp_ $OUT/on150/default-gt $h --baseline $OUT/on150/pnp --line 0.75 --out $OUT/cmp-h150-$H150VAR-pnp
      "$PY" /work/notes/agree.py $OUT/on150/default-gt $h
    fi
  } > "$OUT/agree.txt" 2>&1 || true
  E18=/work/runs18/ens
  "$PY" /work/notes/med.py $B/H-pnp $SG $CG $(for m in $MORE; do echo $E18/$m-nrf24-bp-gt; done) \
    $(for v in $VARIANTS; do done_ $OUT/shipped-$v-gt $OUT/control-$v-gt; done) \
    $(for m in $MORE; do done_ $OUT/$m-$MOREVAR-gt; done) $SD $(done_ $OUT/shipped-$DEFVAR-def) > "$OUT/med.txt"
  # the treatment against PnP on every model, and the mean of the models' ends (scripts/mean_ends.py, §3.80)
  V1=${VARIANTS%% *}
  ALLV=$(done_ $OUT/shipped-$V1-gt $OUT/control-$V1-gt $(for m in $MORE; do echo $OUT/$m-$MOREVAR-gt; done))
  ALLD="$SG $CG $(for m in $MORE; do echo $E18/$m-nrf24-bp-gt; done)"
  cmp_ $ALLD $ALLV --baseline $B/H-pnp --line 0.75 --out $OUT/cmp-all-gt-pnp
  nice -n 10 "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $ALLD --json $OUT/mean-default.json > $OUT/mean-default.txt
  nice -n 10 "$PY" scripts/mean_ends.py ../shared/data/hololens-000 $ALLV --json $OUT/mean-$V1.json > $OUT/mean-$V1.txt
  PYTHONPATH=$PWD "$PY" scripts/invloss19.py /work/runs18/tex/holo.mined.npz shipped=- control=- --report --out "$OUT/grid.json" \
    $(for spec in $GRID; do echo --variant $spec; done) > "$OUT/grid.md"
  cat "$OUT/med.txt" "$OUT/agree.txt"
  for f in $OUT/cmp-*/; do echo "== $f"; cat "$f"/*.md 2>/dev/null | head -30; done > "$OUT/cmp.txt" || true
fi

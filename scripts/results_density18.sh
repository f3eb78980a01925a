#!/usr/bin/env bash
# docs/results.md §3.78 (session 18, helper density18): depth-supervised density for the Nerfels
# (`nerfels train --depth-spread-weight W`: the ray's weights concentrated at the measured depth).
#   PARTS (default "short train check gt def render inv invd ktrain krender kgt depth6 report"; resumable: a finished step is kept):
#     short  pick W: the shipped HoloLens model resumed 300 steps (to 5046) at W = 0, 0.5, 2, 5, and
#            scripts/density18.py on 128 fixed held-out crops (runs/d18/short/table128.txt);
#     train  the treatment: the shipped model resumed to 7000 steps with W (the coordinator's control
#            /work/runs18/tex/ctrl/model.pt is the same command without the flag);
#     check  the shipped model's saved holo-22 run (session 15's nrf24-bp-gt), first 3 pairs, on this tree
#            with the shared inversion cache (the model digest is unchanged by the new field: cache hits);
#     gt     holo-22, 24 + bp, photometric only from the truth (goal 1), the treatment (a new inversion cache);
#     def    the same in the defaults from PnP (goal 2);
#     render scripts/density18.py on all 633 held-out crops: shipped, control, treatment;
#     inv    the density of the Nerfels the pose solve uses: 64 held-out crops, each inverted from itself with
#            the gt run's inversion config (depth-lean), shipped, control, treatment;
#     invd   the same with the fuller `depth` inversion (16 steps of 512 rays, §3.71's best lever);
#     ktrain redkitchen's treatment (the shipped model resumed to 7100 with W; control /work/runs18/tex/kctrl);
#     krender scripts/density18.py on 128 fixed held-out kitchen crops (no cross-view: time): shipped, control, treatment;
#     kgt    kitchen-20 (the first K20N), 24 + bp from the truth, the treatment;
#     depth6 the first D6N (6) holo-22 pairs from the truth with --option inversion_preset=depth (table 3's lever),
#            the treatment and the control (cut for time: session 18's last 13 minutes);
#     report the comparisons (runs/d18/cmp-*).
# Every eval through scripts/runs.sh's ev (one worker, one thread, nice -n 10, /usr/bin/time -v).
#   W=2 bash scripts/results_density18.sh [PART ...]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/d18}
W=${W:-2}
H22N=${H22N:-22}   # holo-22 pairs (cut to the first H22N if the cold inversions do not fit)
D6N=${D6N:-6}      # holo-22 pairs of the depth6 part
K20N=${K20N:-10}   # kitchen-20 pairs: session 18 ran the first 10 (time); K20N=20 for all
WHAT=${*:-short train check gt def render inv invd ktrain krender kgt depth6 report}
has() { [[ " $WHAT " == *" $1 "* ]]; }
P=/work/runs9/pairs; B=/work/runs9/base; S15H=/work/runs15-saved/bstH/bH; S15K=/work/runs15-saved/bstK/bK
C18=/work/runs18/ctrl; T18=/work/runs18/tex
BP="--option brightness=patch --option robust_photo=student-t"
GT="--option preset=noise --option reprojection=false --start gt"
HD="../shared/data/hololens-000 --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress"
KD="../shared/data/7scenes-redkitchen --features sift --match-cache /work/cache/7scenes-redkitchen-sift --workers 1 --threads 1 --no-progress"
mkdir -p "$OUT/pairs"
head -4 $P/holo-22.csv > "$OUT/pairs/holo22-first3.csv"
head -$((H22N + 1)) $P/holo-22.csv > "$OUT/pairs/holo22-n.csv"
head -$((K20N + 1)) $P/kitchen-20.csv > "$OUT/pairs/kitchen20-n.csv"
head -$((D6N + 1)) $P/holo-22.csv > "$OUT/pairs/holo22-d6.csv"
HP=$OUT/pairs/holo22-n.csv

# train NAME DATASET MINED BASE_MODEL ITERS W [EXTRA...]: BASE_MODEL (+ .json) copied to OUT/NAME, resumed to ITERS
train() {
  local name=$1 data=$2 mined=$3 base=$4 iters=$5 w=$6; shift 6
  local dir=$OUT/$name
  if [[ -f "$dir/train.done" ]]; then echo "have $dir"; return; fi
  mkdir -p "$dir"; cp "$base" "$dir/model.pt"; cp "${base%.pt}.json" "$dir/model.json"
  echo "$(date -u +%T) train $dir"
  nice -n 10 /usr/bin/time -v -o "$dir/train.time" env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD \
    "$PY" -m nerfels.cli train "$data" --mined "$mined" --out "$dir/model.pt" --preset textured --resume \
    --iters "$iters" --depth-spread-weight "$w" --quiet "$@" > "$dir/train.log" 2>&1
  touch "$dir/train.done"
}
density() { nice -n 10 env PYTHONPATH=$PWD "$PY" scripts/density18.py "$@"; }

if has short; then
  for w in 0 0.5 2 5; do
    train short/w$w ../shared/data/hololens-000 $T18/holo.mined.npz assets/models/hololens-000/model.pt 5046 $w \
      --report-minutes 1 --cross-view 0 --no-tsne --no-footprint --strip 0 --final-val-crops 128
  done
  S=$OUT/short
  [[ -f $S/table128.txt ]] || density $T18/holo.mined.npz shipped=assets/models/hololens-000/model.pt \
    w0=$S/w0/model.pt w0.5=$S/w0.5/model.pt w2=$S/w2/model.pt w5=$S/w5/model.pt --crops 128 --cross-view 0 \
    --out $S/table128.json > $S/table128.txt
fi
has train && train holo ../shared/data/hololens-000 $T18/holo.mined.npz assets/models/hololens-000/model.pt 7000 $W \
  --report-minutes 4
TM=$OUT/holo/model.pt
HN="--method nerfels --option n_select=24 $BP"
if has check; then
  ev "$OUT/check-nrf24-bp-gt-3" $HD --pairs "$OUT/pairs/holo22-first3.csv" $HN $GT \
    --model assets/models/hololens-000/model.pt --inversion-cache /work/cache/inv-hololens
  samepose "$OUT/check-nrf24-bp-gt-3" "$S15H/nrf24-bp-gt" > "$OUT/check.txt"
  cat "$OUT/check.txt"
fi
has gt && ev "$OUT/holo22-nrf24-bp-gt" $HD --pairs $HP $HN $GT --model $TM --inversion-cache "$OUT/inv-holo"
has def && ev "$OUT/holo22-nrf24-bp-def" $HD --pairs $HP $HN --model $TM --inversion-cache "$OUT/inv-holo"
if has render; then
  [[ -f $OUT/render633.txt ]] || density $T18/holo.mined.npz shipped=assets/models/hololens-000/model.pt \
    control=$T18/ctrl/model.pt treatment=$TM --out $OUT/render633.json > $OUT/render633.txt
  cat $OUT/render633.txt
fi
if has inv; then
  [[ -f $OUT/inverted64.txt ]] || density $T18/holo.mined.npz shipped=assets/models/hololens-000/model.pt \
    control=$T18/ctrl/model.pt treatment=$TM --crops 16 --cross-view 0 --inverted 64 \
    --inversion-from $OUT/holo22-nrf24-bp-gt/results.json --out $OUT/inverted64.json > $OUT/inverted64.txt
  cat $OUT/inverted64.txt
fi
if has invd; then
  [[ -f $OUT/inverted64-depth.txt ]] || density $T18/holo.mined.npz shipped=assets/models/hololens-000/model.pt \
    control=$T18/ctrl/model.pt treatment=$TM --crops 16 --cross-view 0 --inverted 64 --inversion-preset depth \
    --out $OUT/inverted64-depth.json > $OUT/inverted64-depth.txt
  cat $OUT/inverted64-depth.txt
fi
has ktrain && train kitchen ../shared/data/7scenes-redkitchen $T18/kitchen.mined.npz \
  assets/models/7scenes-redkitchen/model.pt 7100 $W --report-minutes 4
if has krender; then
  [[ -f $OUT/krender128.txt ]] || density $T18/kitchen.mined.npz shipped=assets/models/7scenes-redkitchen/model.pt \
    control=$T18/kctrl/model.pt treatment=$OUT/kitchen/model.pt --crops 128 --cross-view 0 \
    --out $OUT/krender128.json > $OUT/krender128.txt
  cat $OUT/krender128.txt
fi
KN="--method nerfels --option n_select=24 $BP $GT"
has kgt && ev "$OUT/K-nrf24-bp-gt" $KD --pairs $OUT/pairs/kitchen20-n.csv $KN --model $OUT/kitchen/model.pt \
  --inversion-cache "$OUT/inv-kitchen"

if has depth6; then
  DI="--option inversion_preset=depth"
  ev "$OUT/holo22-d6-depth-treatment" $HD --pairs $OUT/pairs/holo22-d6.csv $HN $GT $DI --model $TM \
    --inversion-cache "$OUT/inv-holo-depth"
  ev "$OUT/holo22-d6-depth-control" $HD --pairs $OUT/pairs/holo22-d6.csv $HN $GT $DI --model $T18/ctrl/model.pt \
    --inversion-cache "$OUT/inv-ctrl-depth"
fi
if has report; then
  done_() { local v=""; for r in "$@"; do grep -q '"complete": true' "$r/results.json" 2>/dev/null && v="$v $r"; done; echo $v; }
  cmp_() { nice -n 10 env PYTHONPATH=$PWD "$PY" -m nerfels.cli compare "$@" --bootstrap 2000 --overwrite > /dev/null; }
  cut() {  # cut SRC NAME: SRC's results.json on the treatment's holo-22 pairs, as OUT/on/NAME
    on_pairs_of "$1/results.json" "$OUT/holo22-nrf24-bp-gt/results.json" "$OUT/on/$2/results.json"; }
  if [[ -n "$(done_ $OUT/holo22-nrf24-bp-gt)" ]]; then
    cut $B/H-pnp pnp; cut $S15H/nrf24-bp-gt shipped-gt; cut $C18/holo22-nrf24-bp-gt control-gt
    [[ -n "$(done_ $OUT/holo22-nrf24-bp-def)" ]] && { cut $S15H/nrf24-bp-def shipped-def; cut $C18/holo22-nrf24-bp-def control-def; }
    O=$OUT/on
    cmp_ $(done_ $O/shipped-gt $O/control-gt $OUT/holo22-nrf24-bp-gt) --baseline $O/pnp --line 0.75 --out $OUT/cmp-gt-pnp
    cmp_ $(done_ $OUT/holo22-nrf24-bp-gt) --baseline $O/control-gt --line 0.75 --out $OUT/cmp-gt-ctrl
    cmp_ $(done_ $O/control-gt) --baseline $O/shipped-gt --out $OUT/cmp-gt-ctrl-vs-shipped
    if [[ -n "$(done_ $OUT/holo22-nrf24-bp-def)" ]]; then
      cmp_ $(done_ $O/shipped-def $O/control-def $OUT/holo22-nrf24-bp-def) --baseline $O/pnp --line 0.85 --out $OUT/cmp-def-pnp
      cmp_ $(done_ $OUT/holo22-nrf24-bp-def) --baseline $O/control-def --line 0.85 --out $OUT/cmp-def-ctrl
    fi
    "$PY" /work/notes/med.py $O/pnp $O/shipped-gt $O/control-gt $OUT/holo22-nrf24-bp-gt $(done_ $O/shipped-def \
      $O/control-def $OUT/holo22-nrf24-bp-def) > $OUT/med.txt
    { "$PY" /work/notes/agree.py $O/control-gt $OUT/holo22-nrf24-bp-gt; "$PY" /work/notes/agree.py $O/shipped-gt $O/control-gt
      "$PY" /work/notes/agree.py $O/shipped-gt $OUT/holo22-nrf24-bp-gt; } > $OUT/agree-gt.txt || true
    cat $OUT/med.txt
  fi
  DT=$OUT/holo22-d6-depth-treatment; DC=$OUT/holo22-d6-depth-control
  if [[ -n "$(done_ $DT)" && -n "$(done_ $DC)" ]]; then
    dcut() { on_pairs_of "$1/results.json" "$DT/results.json" "$OUT/d6on/$2/results.json"; }
    dcut $B/H-pnp pnp; dcut /work/runs16-saved/render16/r16/lev-depth shipped-depth   # §3.71's lever row
    dcut $OUT/holo22-nrf24-bp-gt treatment-lean; dcut $C18/holo22-nrf24-bp-gt control-lean
    D=$OUT/d6on
    cmp_ $D/shipped-depth $DC $DT $D/control-lean $D/treatment-lean --baseline $D/pnp --line 0.75 --out $OUT/cmp-d6-pnp
    cmp_ $DT --baseline $DC --out $OUT/cmp-d6-ctrl
    cmp_ $DT --baseline $D/treatment-lean --out $OUT/cmp-d6-lean
    "$PY" /work/notes/med.py $D/pnp $D/shipped-depth $DC $DT $D/control-lean $D/treatment-lean > $OUT/d6med.txt; cat $OUT/d6med.txt
  fi
  if [[ -n "$(done_ $OUT/K-nrf24-bp-gt)" ]]; then
    kcut() { on_pairs_of "$1/results.json" "$OUT/K-nrf24-bp-gt/results.json" "$OUT/kon/$2/results.json"; }
    kcut $B/K-pnp pnp; kcut $S15K/K-nrf24-bp-gt shipped
    KC=""; if [[ -n "$(done_ $C18/K-nrf24-bp-gt)" ]]; then kcut $C18/K-nrf24-bp-gt control; KC=$OUT/kon/control; fi
    cmp_ $OUT/kon/shipped $KC $OUT/K-nrf24-bp-gt --baseline $OUT/kon/pnp --line 0.75 --out $OUT/cmp-k-pnp
    cmp_ $OUT/K-nrf24-bp-gt --baseline ${KC:-$OUT/kon/shipped} --out $OUT/cmp-k-ctrl
    "$PY" /work/notes/med.py $OUT/kon/pnp $OUT/kon/shipped $KC $OUT/K-nrf24-bp-gt > $OUT/kmed.txt; cat $OUT/kmed.txt
  fi
fi

#!/usr/bin/env bash
# docs/results.md §3.79 (session 18, helper texture18): a finer texture for the HoloLens Nerfels.
#   PARTS (default "train render check pose report"; resumable: a complete model or run is kept):
#     train   the treatment: the shipped HoloLens model copied to runs/t18/tex31/ and resumed to 7000 steps at
#             --texture-res 31 (16 x 16 resampled to 31 x 31: 31 - 1 is a multiple of 16 - 1, so its render at
#             step 4746 is the shipped one's to float rounding; 32 would not be, docs/results.md §3.79), the
#             coordinator's control (/work/runs18/tex/ctrl: the same command without the flag) beside it;
#     render  scripts/texture_report.py on the shipped model, the control and the treatment (the same 512
#             held-out and 512 training crops, the texel coverage, the roughness); the cross-view PSNR is the
#             training's own report (model.json, --report-minutes 4);
#     check   the shipped model's saved nrf24-bp-gt (session 15) on its first 3 pairs on this tree (the poses
#             must agree: the default path and the inversion cache's key unchanged);
#     pose    goal 1's configuration on holo-22 (24 Nerfels + bp, photometric only from the truth; a cold
#             inversion cache of its own) and the defaults with bp, for the treatment; CUT=N: the first N pairs;
#     fit     table 2: scripts/texture_fit.py on the control (decoder and codes frozen, its textures resampled to
#             16, 31, 61 and fitted alone: 200 steps of 2048 rays at a constant 0.01), scored as in render;
#     report  medians and the pairwise comparisons: against PnP (H-pnp, --line 0.75 / 0.85) and the treatment
#             against the control (--baseline control).
# Every eval through scripts/runs.sh's ev (one worker, one thread, nice -n 10, /usr/bin/time -v).
#   bash scripts/results_texture18.sh [PART ...]   (fit last: its run started after the pose runs)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/t18}
WHAT=${*:-train render check pose report fit}
has() { [[ " $WHAT " == *" $1 "* ]]; }
mkdir -p "$OUT"
MINED=/work/runs18/tex/holo.mined.npz
SHIP=assets/models/hololens-000/model.pt
CTRL=/work/runs18/tex/ctrl/model.pt
S15=/work/runs15-saved/bstH/bH; CR=/work/runs18/ctrl; PNP=/work/runs9/base/H-pnp
PAIRS=/work/runs9/pairs/holo-22.csv
H="../shared/data/hololens-000 --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1 --no-progress"
BP="--option n_select=24 --option brightness=patch --option robust_photo=student-t"
GT="--option preset=noise --option reprojection=false --start gt"

train() {  # train NAME FLAGS...: the shipped model resumed to 7000 steps with FLAGS, in $OUT/NAME
  local name=$1; shift
  local dir=$OUT/$name
  if grep -q '"iters": 7000' "$dir/model.json" 2>/dev/null; then echo "have $dir"; return; fi
  mkdir -p "$dir" && cp $SHIP "$dir/model.pt" && cp "${SHIP%.pt}.json" "$dir/model.json"
  echo "$(date -u +%T) train $dir $*"
  timed "$dir" train "$PY" -m nerfels.cli train ../shared/data/hololens-000 --mined $MINED --out "$dir/model.pt" \
    --preset textured --resume --iters 7000 --report-minutes 4 "$@" --quiet > "$dir/train.log" 2>&1
}

if has train; then
  train tex31 --texture-res 31
fi

if has render; then
  "$PY" scripts/texture_report.py $MINED $OUT/render.json $SHIP $CTRL $OUT/tex31/model.pt \
    --labels shipped,control,tex31 | tee $OUT/render.md
  "$PY" - $SHIP $CTRL $OUT/tex31/model.pt <<'EOF' | tee $OUT/crossview.md
import json, sys
print("| model | val PSNR (its report) | train PSNR | cross-view 0-5 | 5-10 | 10-20 | reports cut |")
print("|---|---|---|---|---|---|---|")
for path in sys.argv[1:]:
    d = json.load(open(path.replace(".pt", ".json")))
    cv = d["cross_view_psnr"]
    cells = [f"{v:.2f} ({n})" if v is not None else "-" for v, n in zip(cv["nerfel"], cv["n"])][:3]
    print(f"| {path} | {d['val_psnr']:.2f} | {d['train_psnr']:.2f} | " + " | ".join(cells)
          + f" | {d.get('reports', {}).get('capped') or '-'} |")
EOF
fi

if has check; then
  head -4 $PAIRS > $OUT/holo22-first3.csv
  ev $OUT/check-shipped-gt $H --pairs $OUT/holo22-first3.csv --method nerfels --model $SHIP \
    --inversion-cache /work/cache/inv-hololens $BP $GT
  "$PY" - $OUT/check-shipped-gt/results.json $S15/nrf24-bp-gt/results.json <<'EOF'
import json, sys
import numpy as np
new = {(p["ref"], p["query"]): p for p in json.load(open(sys.argv[1]))["pairs"]}
old = {(p["ref"], p["query"]): p for p in json.load(open(sys.argv[2]))["pairs"]}
d = max(float(np.abs(np.array(p["T_query_ref"]) - np.array(old[k]["T_query_ref"])).max()) for k, p in new.items())
print(f"check: {len(new)} pairs, largest |dT| against session 15's nrf24-bp-gt: {d:.3g}")
EOF
fi

if has pose; then
  P=$PAIRS
  if [[ -n "${CUT:-}" ]]; then head -$((CUT + 1)) $PAIRS > $OUT/holo22-first$CUT.csv; P=$OUT/holo22-first$CUT.csv; fi
  NM="--method nerfels --model $OUT/tex31/model.pt --inversion-cache $OUT/inv-tex31 $BP"
  ev $OUT/tex31-gt $H --pairs $P $NM $GT
  ev $OUT/tex31-def $H --pairs $P $NM
fi

if has report; then
  for d in $S15/nrf24-bp-gt $CR/holo22-nrf24-bp-gt $OUT/tex31-gt $S15/nrf24-bp-def $CR/holo22-nrf24-bp-def $OUT/tex31-def; do
    [[ -f $d/results.json ]] && "$PY" /work/notes/med.py $d
    [[ -f $d.time ]] && echo "  cpu $(cpu $d) s"
  done
  cmp() {  # cmp NAME BASELINE LINE RUN...
    local name=$1 base=$2 line=$3; shift 3
    PYTHONPATH=$PWD "$PY" -m nerfels.cli compare "$@" --baseline "$base" --line "$line" --out $OUT/cmp-$name > /dev/null
    echo "== $name"; sed -n '/paired/,$p' $OUT/cmp-$name/table.md
  }
  cmp gt-pnp $PNP 0.75 $S15/nrf24-bp-gt $CR/holo22-nrf24-bp-gt $OUT/tex31-gt
  cmp def-pnp $PNP 0.85 $S15/nrf24-bp-def $CR/holo22-nrf24-bp-def $OUT/tex31-def
  cmp gt-ctrl $CR/holo22-nrf24-bp-gt 0.75 $OUT/tex31-gt
  cmp gt-ship $S15/nrf24-bp-gt 0.75 $CR/holo22-nrf24-bp-gt $OUT/tex31-gt
  cmp def-ctrl $CR/holo22-nrf24-bp-def 0.85 $OUT/tex31-def
  # how far apart the ends are (the same minimum?): the control and the treatment, each from the shipped model
  for a in "$S15/nrf24-bp-gt $CR/holo22-nrf24-bp-gt" "$S15/nrf24-bp-gt $OUT/tex31-gt" "$CR/holo22-nrf24-bp-gt $OUT/tex31-gt" \
           "$S15/nrf24-bp-def $CR/holo22-nrf24-bp-def" "$CR/holo22-nrf24-bp-def $OUT/tex31-def"; do
    "$PY" /work/notes/agree.py $a | tail -1
  done
fi

if has fit; then
  [[ -s $OUT/fit.json ]] && grep -q '"texture_res": 61' $OUT/fit.json && echo "have $OUT/fit.json" || \
    timed $OUT fit "$PY" scripts/texture_fit.py $CTRL $MINED $OUT/fit.json --res 16,31,61 --steps 200 --rays 2048 \
      --lr 0.01 > $OUT/fit.md
  cat $OUT/fit.md
fi

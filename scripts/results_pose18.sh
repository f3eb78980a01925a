#!/usr/bin/env bash
# docs/results.md §3.77: frame poses refined while the Nerfels train (session 18, helper pose18).
#   PARTS=check3 bash scripts/results_pose18.sh  # session 15's saved Nerfels runs, first 3 pairs, on this tree
#   PARTS=lr     bash scripts/results_pose18.sh  # the rate: 300 steps from the shipped model per rate
#   PARTS=plant  bash scripts/results_pose18.sh  # planted per-frame errors on the demo room, recovered? (the slow test, and table 5)
#   PARTS=train  bash scripts/results_pose18.sh  # the treatment: the shipped model resumed to 7000 with the corrections
#   PARTS=eval   bash scripts/results_pose18.sh  # goal 1 / goal 2 configurations on holo-22 with the treatment
#   PARTS=cmp    bash scripts/results_pose18.sh  # against PnP and pairwise against the control (--line 0.75 / 0.85)
#   PARTS=render bash scripts/results_pose18.sh  # the treatment's render figures on the control's crops and pairs
#   PARTS=rep    bash scripts/results_pose18.sh  # the treatment again with other ray draws (seed 1), and its goal-1 run
#   PARTS=truth  bash scripts/results_pose18.sh  # the corrections against the truth's disagreement with the matches
#   PARTS=report bash scripts/results_pose18.sh  # the render figures of the models from their model.json
# LR (default 3e-4) is the treatment's --frame-pose-lr; N22 cuts holo-22 to its first N pairs.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/runs.sh
OUT=${OUT:-runs/p18}
LR=${LR:-3e-4}
B=/work/runs9/base
BH=/work/runs15-saved/bstH/bH
CTRL=/work/runs18/tex/ctrl/model.pt
CTRLEV=/work/runs18/ctrl
MINED=/work/runs18/tex/holo.mined.npz
H=(../shared/data/hololens-000 --features sift --match-cache /work/cache/hololens-000-sift --workers 1 --threads 1
   --no-progress)
BP=(--option brightness=patch --option robust_photo=student-t --option n_select=24)
PH=(--option preset=noise --option reprojection=false)
P22=/work/runs9/pairs/holo-22.csv
T17=/work/runs17-saved/truth17
mkdir -p "$OUT"
first() { head -n $(( $2 + 1 )) "$1" > "$OUT/$(basename "$1" .csv)-first$2.csv"; echo "$OUT/$(basename "$1" .csv)-first$2.csv"; }
pairs22() { if [ -n "${N22:-}" ]; then first $P22 "$N22"; else echo $P22; fi; }
nrf() { echo --method nerfels --model "$1" --inversion-cache "$2"; }
for part in ${PARTS:-report}; do case $part in
check3)
  p=$(first $P22 3)
  ev "$OUT/c3/nrf24-bp-gt" "${H[@]}" --pairs "$p" $(nrf assets/models/hololens-000/model.pt /work/cache/inv-hololens) \
    "${BP[@]}" "${PH[@]}" --start gt
  ev "$OUT/c3/nrf24-bp-def" "${H[@]}" --pairs "$p" $(nrf assets/models/hololens-000/model.pt /work/cache/inv-hololens) "${BP[@]}"
  for r in gt def; do "$PY" /work/notes/agree.py "$BH/nrf24-bp-$r" "$OUT/c3/nrf24-bp-$r"; done ;;
lr)
  timed "$OUT" lrpick "$PY" scripts/pose18_lrpick.py 300 "$OUT/lrpick" 0 1e-4 3e-4 1e-3 ;;
plant)
  [ -s "$OUT/demo.mined.npz" ] || "$PY" -m nerfels.cli mine /work/runs9/demo-room --out "$OUT/demo.mined" --quiet
  timed "$OUT" plant "$PY" scripts/pose18_plant.py 1e-3 400 12 "$OUT/demo.mined.npz"
  timed "$OUT" plant-test "$PY" -m pytest -q -p no:cacheprovider tests/train/test_frame_poses.py -k planted ;;
train)
  mkdir -p "$OUT/pose"
  if [ ! -s "$OUT/pose/model.json" ] || ! grep -q frame_poses "$OUT/pose/model.json"; then
    cp assets/models/hololens-000/model.pt assets/models/hololens-000/model.json "$OUT/pose/"
    timed "$OUT" train-pose "$PY" -m nerfels.cli train ../shared/data/hololens-000 --mined $MINED \
      --out "$OUT/pose/model.pt" --preset textured --resume --iters 7000 --report-minutes 4 --frame-pose-lr "$LR" \
      --quiet > "$OUT/pose/train.log" 2>&1
  fi ;;
eval)
  p=$(pairs22)
  ev "$OUT/ev/holo22-pose-gt" "${H[@]}" --pairs "$p" $(nrf "$OUT/pose/model.pt" "$OUT/inv-pose") "${BP[@]}" "${PH[@]}" \
    --start gt
  ev "$OUT/ev/holo22-pose-def" "${H[@]}" --pairs "$p" $(nrf "$OUT/pose/model.pt" "$OUT/inv-pose") "${BP[@]}" ;;
cmp)
  for r in gt def; do
    line=0.75; [ $r = def ] && line=0.85
    T="$OUT/ev/holo22-pose-$r"
    C="$CTRLEV/holo22-nrf24-bp-$r"
    S="$BH/nrf24-bp-$r"
    if [ -n "${N22:-}" ]; then   # the baselines cut to the treatment's pairs
      for x in C S; do on_pairs_of "${!x}/results.json" "$T/results.json" "$OUT/cut/$x-$r/results.json"; done
      C="$OUT/cut/C-$r"; S="$OUT/cut/S-$r"
    fi
    PYTHONPATH=$PWD "$PY" -m nerfels.cli compare "$T" "$C" "$S" --baseline $B/H-pnp --line $line --out "$OUT/cmp/$r-pnp"
    PYTHONPATH=$PWD "$PY" -m nerfels.cli compare "$T" "$S" --baseline "$C" --line $line --out "$OUT/cmp/$r-ctrl"
    "$PY" /work/notes/med.py "$T" "$C" "$S"
    "$PY" /work/notes/agree.py "$T" "$C"
  done ;;
render)
  timed "$OUT" render "$PY" scripts/pose18_render.py $MINED "$OUT/pose/model.pt" --json "$OUT/render.json" ;;
rep)
  mkdir -p "$OUT/rep"
  [ -s "$OUT/rep/t1/model.pt" ] || timed "$OUT/rep" train-t1 "$PY" scripts/pose18_replicate.py $MINED \
    assets/models/hololens-000/model.pt "$OUT/rep/t1/model.pt" --seed 1 --frame-pose-lr "$LR"
  ev "$OUT/ev/holo22-rep-t1-gt" "${H[@]}" --pairs $P22 $(nrf "$OUT/rep/t1/model.pt" "$OUT/inv-rep-t1") "${BP[@]}" "${PH[@]}" \
    --start gt
  PYTHONPATH=$PWD "$PY" -m nerfels.cli compare "$OUT/ev/holo22-rep-t1-gt" "$OUT/ev/holo22-pose-gt" \
    --baseline "$CTRLEV/holo22-nrf24-bp-gt" --line 0.75 --out "$OUT/cmp/rep-ctrl"
  PYTHONPATH=$PWD "$PY" -m nerfels.cli compare "$OUT/ev/holo22-rep-t1-gt" --baseline $B/H-pnp --line 0.75 --out "$OUT/cmp/rep-pnp"
  "$PY" /work/notes/agree.py "$OUT/ev/holo22-rep-t1-gt" "$OUT/ev/holo22-pose-gt"
  "$PY" - "$OUT/pose/model.pt" "$OUT/rep/t1/model.pt" <<'PYEOF'
import sys, numpy as np
from nerfels.train.frame_poses import read_frame_poses
a, b = (read_frame_poses(p) for p in sys.argv[1:3])
o = a.observed & b.observed
A, B = a.twist[o] - a.twist[o].mean(0), b.twist[o] - b.twist[o].mean(0)
cos = (A[:, :3] * B[:, :3]).sum(1) / np.maximum(np.linalg.norm(A[:, :3], axis=1) * np.linalg.norm(B[:, :3], axis=1), 1e-30)
print(f"{o.sum()} frames: the two runs' corrections, correlation wx/wy/wz/tx/ty/tz",
      "/".join(f"{np.corrcoef(A[:, k], B[:, k])[0, 1]:+.2f}" for k in range(6)),
      f"; rotation vectors {np.degrees(np.median(np.arccos(np.clip(cos, -1, 1)))):.0f} deg apart (median);",
      f"sizes {np.degrees(np.median(np.linalg.norm(A[:, :3], axis=1))):.3f} / {np.degrees(np.median(np.linalg.norm(B[:, :3], axis=1))):.3f} deg,",
      f"their difference {np.degrees(np.median(np.linalg.norm(A[:, :3] - B[:, :3], axis=1))):.3f} deg")
PYEOF
  ;;
collect)
  timed "$OUT" collect150 "$PY" scripts/gt_floor.py collect ../shared/data/hololens-000 /work/runs9/pairs/holo-150-ok.csv \
    "$OUT/H150-data.npz" --match-cache /work/cache/hololens-000-sift ;;
truth)
  for s in "h22:$T17/h22/truth.json" "h150:$T17/s17/holo150ok/truth.json"; do
    n=${s%%:*}; f=${s#*:}
    pnp=$B/H-pnp/results.json; [ $n = h150 ] && pnp=$B/H150-pnp/results.json
    extra=(); [ $n = h150 ] && extra=(--matches "$OUT/H150-data.npz")
    PYTHONPATH=$PWD "$PY" scripts/frame_pose_truth.py "$OUT/pose/model.pt" "$f" --pnp "$pnp" "${extra[@]}" \
      --json "$OUT/truth-$n.json"
  done ;;
report)
  "$PY" - "$OUT/pose/model.json" "${CTRL%.pt}.json" assets/models/hololens-000/model.json <<'PYEOF'
import json, sys
for path in sys.argv[1:]:
    d = json.load(open(path))
    cv = d.get("cross_view_psnr") or {}
    fp = d.get("frame_poses") or {}
    print(path, f"iters {d['iters']} val {d['val_psnr']:.3f} train {d['train_psnr']:.3f} gap {d['train_psnr'] - d['val_psnr']:.3f}",
          "val corrected", d.get("val_psnr_corrected"), "cross-view", cv.get("bins"), cv.get("nerfel"), cv.get("n"),
          "reports", d.get("reports"),
          "corrections deg", fp.get("rotation_deg"), "cm", fp.get("translation_cm"))
PYEOF
  ;;
*) echo "unknown part $part"; exit 1 ;;
esac; done

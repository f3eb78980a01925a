#!/bin/bash
# docs/results.md §3.41 (session 11): the causes of issue 20 item 5 planted into the exact demo room,
# each alone and all together (`nerfels degrade --preset NAME`), and each method's photometric-only
# drift from the exact truth; then `python scripts/planted_report.py runs/planted/ev`.
# Resumable (a complete results.json is skipped); VARIANTS / METHODS select, e.g.
#   VARIANTS="clean all" METHODS="simulated nerfels-pnp direct-pnp" bash scripts/results_planted.sh
# (as run: METHODS="pnp direct direct-p6 planar nerfels" for every variant first, then the line above,
# then METHODS=simulated).
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY="nice -n 10 /work/main/.venv/bin/python"
N="$PY -m nerfels.cli"
P=/work/runs9/pairs/synth-20.csv; B=runs/planted; ROOM=/work/runs9/demo-room   # 320x240, seed 0, 60 frames
G="--start gt --option reprojection=false"
VARIANTS=${VARIANTS:-"clean depth-noise registration exposure depth-edges blur rolling-shutter all"}
METHODS=${METHODS:-"pnp direct direct-p6 planar nerfels simulated"}
mkdir -p $B/rooms $B/ev
for v in $VARIANTS; do
  case $v in  # the extra variants: other measured magnitudes
    depth-noise-kinect) how="--preset depth-noise --set depth_noise_a=0.0002 --set depth_noise_b=0.0008";;  # redkitchen's
    registration-holo) how="--set depth_shift_px=0.6,0.6";;  # HoloLens' (+1, +1) px at 540 px wide
    blur-long) how="--set blur_exposure=0.5";;
    rs-half) how="--set rs_tau=0.05";;
    rs-blur) how="--preset rolling-shutter --preset blur";;
    *) how="--preset $v";;
  esac
  [ $v = clean ] || [ -f $B/rooms/$v/degrade.json ] || $N degrade $ROOM $B/rooms/$v $how --quiet
done
for v in $VARIANTS; do
  if [ $v = clean ]; then D=$ROOM; else D=$B/rooms/$v; fi
  A="$D --pairs $P --features sift --match-cache $B/match-sift --workers 1 --threads 1 --no-progress"
  for m in $METHODS; do
    out=$B/ev/$v-$m; grep -q '"complete": true' $out/results.json 2>/dev/null && continue
    case $m in
      pnp) opts="--method pnp";;
      direct) opts="--method direct $G";;
      direct-p6) opts="--method direct --option direct_patches=6 $G";;
      planar) opts="--method planar $G --option preset=noise";;
      simulated) opts="--method simulated $G --option preset=noise";;
      nerfels) opts="--method nerfels --model assets/demo/model.pt --inversion-cache $B/inv/$v $G --option preset=noise";;
      nerfels-pnp) opts="--method nerfels --model assets/demo/model.pt --inversion-cache $B/inv/$v";;
      direct-pnp) opts="--method direct";;
    esac
    /usr/bin/time -f "$out %U user %e wall" $N eval $A $opts --out $out
  done
done

#!/usr/bin/env bash
# The textured models shipped in assets/ (issue 12), from the shared data and the demo recipe.
#
#   bash scripts/make_textured_models.sh [DATA] [WORK]
#
# Each: mine (the default `sift` preset, 256 Nerfels, 32 px crops), then `nerfels train
# --preset textured` on one torch thread, 25 minutes of training in all, with its
# reports (val PSNR against planar patches, the cross-view PSNR, strips, t-SNE).  The
# shipped HoloLens and redkitchen models were trained in two sessions: 12 minutes, then
# `--resume --minutes 25` (the learning-rate schedule follows the new limit, so it rose
# again at the resume); the demo model in one.  Training stops on time, so a rerun on
# another machine or load gives another model: the figures in docs/results.md §2 are
# those of the shipped files.
set -euo pipefail
DATA=${1:-../shared/data}
WORK=${2:-runs/tex}
N=${NERFELS:-.venv/bin/nerfels}
MINUTES=${MINUTES:-25}
mkdir -p "$WORK"

"$N" mine "$DATA/hololens-000" --out "$WORK/holo.mined" --quiet
"$N" mine "$DATA/7scenes-redkitchen" --max-frames 250 --out "$WORK/kitchen.mined" --quiet
# the demo room: the scene `nerfels demo` renders from assets/demo/recipe.json
"$N" synth "$WORK/demo-scene" --seed 0 --frames 60 --width 320 --height 240 --workers 1 --quiet --overwrite
"$N" mine "$WORK/demo-scene" --out "$WORK/demo.mined" --quiet

"$N" train "$DATA/hololens-000" --overwrite --mined "$WORK/holo.mined.npz" --out "$WORK/holo/model.pt" \
  --preset textured --minutes "$MINUTES" --quiet
"$N" train "$DATA/7scenes-redkitchen" --overwrite --mined "$WORK/kitchen.mined.npz" --out "$WORK/kitchen/model.pt" \
  --preset textured --minutes "$MINUTES" --quiet
"$N" train "$WORK/demo-scene" --overwrite --mined "$WORK/demo.mined.npz" --out "$WORK/demo/model.pt" \
  --preset textured --minutes "$MINUTES" --val-crops 48 --final-val-crops 256 --quiet

mkdir -p assets/models/hololens-000 assets/models/7scenes-redkitchen
for f in model.pt model.json model.tsne.npy; do
  cp "$WORK/holo/$f" assets/models/hololens-000/
  cp "$WORK/kitchen/$f" assets/models/7scenes-redkitchen/
  cp "$WORK/demo/$f" assets/demo/
done

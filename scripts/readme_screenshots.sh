#!/usr/bin/env bash
# The README's screenshots of the viewer's tabs, regenerated from the demo and checked
# (nerfels_viz.viser_app.tabshots: the verdict, legends, a curve in every chart, no
# clipped tick labels); exits non-zero when a tab fails its checks.  `make screenshots`.
#   bash scripts/readme_screenshots.sh [PYTHON] [OUT]   (default: python, docs/figures)
set -euo pipefail
PY=${1:-python}
OUT=${2:-docs/figures}
DEMO=${DEMO:-/tmp/nerfels-screenshots-demo}
"$PY" -m nerfels.cli demo --headless --out "$DEMO"
"$PY" -m nerfels_viz.viser_app.screenshots "$DEMO/scene" --model assets/demo/model.pt \
    --ref frame-000010 --query frame-000018 --features sift-v1 --method nerfels \
    --options "preset=paper-real;inversion_crop_size=32" --compare nerfels,planar \
    --basin-grid 2 --basin-max-t 0.1 --basin-max-r 5 --basin-per-cell 1 \
    --tabs --size 1400x900 --out "$OUT"

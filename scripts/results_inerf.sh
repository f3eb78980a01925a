#!/usr/bin/env bash
# Reproduces docs/results.md §4 (issue 7, "iNeRF on a full-scene NeRF").
#
# Usage: bash scripts/results_inerf.sh [STAGE ...]
#   stages (default: all, in this order):
#     train    scene NeRFs (cpu preset, 8 training minutes, first 250 frames, 1 thread) of
#              hololens-000 and 7scenes-redkitchen -> $RES/inerf/{holo,kitchen}-scene.{pt,json,png},
#              docs/figures/inerf-heldout-{holo,kitchen}.png
#     eval     nerfels eval --method inerf (preset cpu: 100 iterations of 512 rays) with sift
#              on the first $PAIRS pairs (default 30) of each sequence's pairs file
#     speed    it/s of the iNeRF preset (2048 rays) on the first 2 pairs, 20 iterations each
#     renders  docs/figures/inerf-renders.png: each sequence's first query frame, real vs the
#              scene NeRF at the ground-truth pose and at two perturbed poses
#     compare  PnP on the same pairs, nerfels compare (with Nerfel runs when present);
#              docs/figures/inerf-curves-<sequence>.png
# Needs ../shared/data and $RES/pairs/*.csv (scripts/results_pnp.sh).
# Every eval resumes: rerunning computes only the pairs not yet done.
set -euo pipefail
DATA=${DATA:-../shared/data}
RES=${RES:-runs/results}
PAIRS=${PAIRS:-30}
NERFELS=${NERFELS:-.venv/bin/nerfels}
PY=${PY:-.venv/bin/python}
OUT=$RES/inerf
STAGES=${*:-train eval speed renders compare}
SEQS="hololens-000:holo 7scenes-redkitchen:kitchen"
mkdir -p "$OUT" docs/figures

for stage in $STAGES; do
  case $stage in
  train)
    for s in $SEQS; do
      ds=${s%%:*}; short=${s##*:}
      [ -f "$OUT/$short-scene.json" ] && { cp "$OUT/$short-scene.png" "docs/figures/inerf-heldout-$short.png"; continue; }
      $NERFELS train-scene "$DATA/$ds" --out "$OUT/$short-scene.pt" --preset cpu --minutes 8 --max-frames 250 \
        --threads 1 --val-minutes 4
      cp "$OUT/$short-scene.png" "docs/figures/inerf-heldout-$short.png"
    done ;;
  eval)
    for s in $SEQS; do
      ds=${s%%:*}; short=${s##*:}
      $NERFELS eval "$DATA/$ds" --pairs "$RES/pairs/$ds.csv" --method inerf --model "$OUT/$short-scene.pt" \
        --features sift --max-pairs "$PAIRS" --threads 1 --workers 1 --option preset=cpu --out "$OUT/$ds-sift"
    done ;;
  speed)
    for s in $SEQS; do
      ds=${s%%:*}; short=${s##*:}
      $NERFELS eval "$DATA/$ds" --pairs "$RES/pairs/$ds.csv" --method inerf --model "$OUT/$short-scene.pt" \
        --features sift --max-pairs 2 --threads 1 --workers 1 --option preset=inerf --option iters=20 \
        --out "$OUT/$ds-sift-speed-inerf"
    done ;;
  renders)
    $PY - "$DATA" "$RES" <<'EOF'
import sys
import numpy as np, torch, cv2
torch.set_num_threads(1)
from nerfels.data import open_sequence
from nerfels.data.pairs import read_pairs_csv
from nerfels.geometry import se3_exp
from nerfels.train.scene import load_scene_nerf, downsample_frame

data, res = sys.argv[1], sys.argv[2]
# perturbations in the camera frame (left update on T_cam_world): (label, [omega (rad), v (m)])
perturb = [("gt", np.zeros(6)), ("2 deg, 10 cm", np.r_[0, np.deg2rad(2), 0, 0.10, 0, 0]),
           ("5 deg, 25 cm", np.r_[np.deg2rad(3), np.deg2rad(4), 0, 0.15, -0.1, 0.17])]
rows = []
for ds, short in (("hololens-000", "holo"), ("7scenes-redkitchen", "kitchen")):
    seq = open_sequence(f"{data}/{ds}")
    model = load_scene_nerf(f"{res}/inerf/{short}-scene.pt")
    name = read_pairs_csv(f"{res}/pairs/{ds}.csv")[0].query
    f = seq[name]
    rgb, _, K = downsample_frame(f.rgb, f.depth, f.K, 2)
    h, w = rgb.shape[:2]
    tiles = [rgb]
    for label, xi in perturb:
        T_cam_world = se3_exp(torch.as_tensor(xi)).numpy() @ np.linalg.inv(f.T_world_cam)
        img, _, _ = model.render_image(K, np.linalg.inv(T_cam_world), w, h)
        tiles.append((np.clip(img, 0, 1) * 255).astype(np.uint8))
        print(ds, name, label, "rendered", flush=True)
    labels = [f"{ds} {name} real"] + [f"scene NeRF @ {l}" for l, _ in perturb]
    for t, l in zip(tiles, labels):
        cv2.putText(t, l, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    row = np.concatenate([cv2.resize(t, (320, 320 * h // w)) for t in tiles], 1)
    rows.append(row)
width = max(r.shape[1] for r in rows)
img = np.concatenate([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows], 0)
cv2.imwrite("docs/figures/inerf-renders.png", img[..., ::-1])
print("wrote docs/figures/inerf-renders.png")
EOF
    ;;
  compare)
    for s in $SEQS; do
      ds=${s%%:*}
      # PnP on the same first $PAIRS pairs (seconds: sift + RANSAC only), so the curves
      # compare like with like; the same per-pair seeds as $RES/pnp/$ds-sift
      $NERFELS eval "$DATA/$ds" --pairs "$RES/pairs/$ds.csv" --method pnp --features sift --max-pairs "$PAIRS" \
        --threads 1 --workers 1 --out "$OUT/$ds-sift-pnp"
      runs=("$OUT/$ds-sift-pnp" "$OUT/$ds-sift")
      [ -f "$RES/refine/$ds-sift-nerfels/results.json" ] && runs+=("$RES/refine/$ds-sift-nerfels")
      $NERFELS compare --overwrite "${runs[@]}" --out "$OUT/$ds-compare"
      cp "$OUT/$ds-compare/curves.png" "docs/figures/inerf-curves-$ds.png"
    done ;;
  *) echo "unknown stage $stage" >&2; exit 2 ;;
  esac
done

#!/usr/bin/env bash
# Makes assets/demo/, the embedded default of `nerfels demo` (assets/README.md says what
# each file is and how the demo pair was chosen).
#
#   1. the scene: the seed-0 synthetic room, 60 frames at 320x240 (~5 s);
#   2. the model: SIFT-mined, `textured` preset, 25 minutes on one torch thread -- the
#      demo run of scripts/make_textured_models.sh, which made the shipped model (the
#      `cpu-mlp` model it replaced, 6 minutes of `cpu`, is kept as model-cpu-mlp.pt).  It
#      is taken from MODEL_DIR (default runs/tex/demo) when that exists, else (or with
#      RETRAIN=1) trained again here; training stops on time, so a retrained model is a
#      similar one, not the same bytes;
#   3. a check that the model belongs to the regenerated scene: re-mine the scene and
#      validate on the held-out crops that model.json lists -- the PSNR must equal
#      model.json's (it did to the last digit: 21.0862 dB);
#   4. recipe.json (SynthConfig + the content digest nerfels demo checks) and pairs.csv;
#   5. the candidate pairs of the demo (each `nerfels solve`d once; ~10 min on 2 shared
#      cores; results cached in WORK/candidates) and pair.json.
#
# Usage: bash scripts/make_demo_assets.sh [WORK_DIR]     (default runs/demo-assets)
# Timings are wall-clock on whatever else the machine runs: record `uptime` beside them.
set -euo pipefail
WORK=${1:-runs/demo-assets}
MODEL_DIR=${MODEL_DIR:-runs/tex/demo}
NERFELS=${NERFELS:-.venv/bin/nerfels}
PY=${PY:-.venv/bin/python}
ASSETS=assets/demo
mkdir -p "$WORK/candidates" "$ASSETS"
uptime

# 1. scene (the same command scripts/results_train.sh runs for runs/train/synth-s0)
"$NERFELS" synth "$WORK/scene" --seed 0 --frames 60 --width 320 --height 240 --workers 1 --quiet --overwrite

# 2. model
if [ "${RETRAIN:-0}" = 1 ] || [ ! -f "$MODEL_DIR/model.pt" ]; then
  MODEL_DIR="$WORK/model"
  "$NERFELS" mine "$WORK/scene" --out "$WORK/synth" --quiet
  "$NERFELS" train "$WORK/scene" --overwrite --mined "$WORK/synth.npz" --out "$MODEL_DIR/model.pt" --preset textured \
    --minutes 25 --val-minutes 2 --val-crops 48 --final-val-crops 256 --threads 1 --quiet
fi
cp "$MODEL_DIR/model.pt" "$MODEL_DIR/model.json" "$MODEL_DIR/model.tsne.npy" "$ASSETS/"

# 3. the model was trained on exactly this scene
"$PY" - "$WORK/scene" "$WORK/check" "$ASSETS/model.pt" <<'PYEOF'
"""Re-mine the regenerated scene and validate the model on model.json's held-out crops."""
import json, sys
from pathlib import Path
import numpy as np, torch
from nerfels.mining import MiningConfig, mine_dataset
from nerfels.train import load_model, validate

scene, check, model_path = sys.argv[1], sys.argv[2], Path(sys.argv[3])
torch.set_num_threads(1)
report = json.loads(model_path.with_suffix(".json").read_text())
mined, _ = mine_dataset(scene, check, MiningConfig(features="sift"), progress=False)
model = load_model(model_path)
rows = np.asarray(report["validation"]["per_crop"]["row"])
rep = validate(model.decoder, model.latents, mined, model.render_config, background=model.config.background, rows=rows)
print(f"validation on the regenerated scene: {rep.val_psnr:.4f} dB (model.json: {report['val_psnr']:.4f} dB), "
      f"planar {rep.planar.psnr_masked:.4f} dB (model.json: {report['validation']['planar']['psnr_masked']:.4f} dB)")
if abs(rep.val_psnr - report["val_psnr"]) > 1e-6:
    sys.exit("the model does not belong to the regenerated scene: retrain it (RETRAIN=1)")
PYEOF

# 4. recipe and pairs
"$PY" -c "import sys; from nerfels_viz.cli_demo import write_recipe; write_recipe(sys.argv[1], sys.argv[2])" \
  "$WORK/scene" "$ASSETS/recipe.json"
"$NERFELS" pairs "$WORK/scene" --stride 1 --min-overlap 0.4 --max-overlap 0.8 --overwrite --out "$ASSETS/pairs.csv"
chmod 644 "$ASSETS"/*

# 5. candidates: frames 8 apart from every 10th reference (55-75% overlap, 8-35 deg),
#    gt matches with 4 px keypoint noise and SIFT, the two joint-optimisation presets
for pair in "0 8" "10 18" "20 28" "30 38"; do
  set -- $pair
  ref=$(printf "frame-%06d" "$1"); query=$(printf "frame-%06d" "$2")
  for run in "gt 4 paper-real" "gt 4 paper-synthetic" "sift 0 paper-real" "sift 0 paper-synthetic"; do
    set -- $run
    out="$WORK/candidates/${ref}_${query}_$1_$3.json"
    [ -f "$out" ] && continue
    "$NERFELS" solve "$WORK/scene" --ref "$ref" --query "$query" --model "$ASSETS/model.pt" --features "$1" \
      --keypoint-noise "$2" --option inversion_crop_size=32 --option "preset=$3" --threads 1 --json > "$out.tmp"
    mv "$out.tmp" "$out"
  done
done
"$PY" - "$WORK/candidates" <<'PYEOF'
"""The candidates' PnP and final errors, and how far the refinement moved the pose."""
import json, sys
from pathlib import Path
import numpy as np
from nerfels.geometry.numpy_ops import pose_errors_np
print("| pair | features | preset | inliers | PnP t (m) / R (deg) | final t (m) / R (deg) | moved t (m) / R (deg) | s |")
print("|---|---|---|---|---|---|---|---|")
for p in sorted(Path(sys.argv[1]).glob("*.json")):
    d = json.loads(p.read_text())
    i, f = d["errors"]["initial"], d["errors"]["final"]
    mt, mr = pose_errors_np(np.asarray(d["T_query_ref"]), np.asarray(d["T_query_ref_init"]))
    feats = d["features"] + (" 4 px" if d["features"] == "gt" else "")
    print(f"| {d['ref'][-2:]}-{d['query'][-2:]} | {feats} | {p.stem.rsplit('_', 1)[1]} | {d['n_inliers']} | "
          f"{i['t_err_m']:.4f} / {i['r_err_deg']:.3f} | {f['t_err_m']:.4f} / {f['r_err_deg']:.3f} | "
          f"{float(mt):.4f} / {float(mr):.3f} | {d['seconds']['total']:.1f} |")
PYEOF

# the demo pair (assets/README.md: why this one)
cat > "$ASSETS/pair.json" <<'EOF'
{
 "ref": "frame-000010",
 "query": "frame-000018",
 "method": "nerfels",
 "features": "sift",
 "keypoint_noise_px": 0.0,
 "seed": 0,
 "options": {"preset": "paper-real", "inversion_crop_size": 32},
 "chosen": "of 16 candidates (assets/README.md), the one with the default preset (paper-real, 200 iterations) whose refinement lowers both errors and moves the estimate most in rotation"
}
EOF
uptime

#!/bin/bash
# docs/results.md §3.34 table 1: render fidelity at the truth, holo-22 first 8 pairs, one lever at a time (run from the repository root)
cd "$(dirname "$0")/.." && mkdir -p runs/fid
PY="nice -n 10 env PYTHONPATH=$(pwd) OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 ${PYTHON:-python} scripts/render_fidelity.py"
H="../shared/data/hololens-000 /work/runs9/pairs/holo-22.csv"
C="--model assets/models/hololens-000/model.pt --max-pairs 8 --features sift --match-cache /work/cache/hololens-000-sift"
PF="--prefilter 0,0.15,0.25,0.35,0.5"
$PY $H runs/fid/h-base.jsonl $C --inversion-cache /work/cache/inv-hololens $PF --label base
$PY $H runs/fid/h-ps32.jsonl $C --inversion-cache /work/cache/inv-hololens $PF --label patch_size=32 --option patch_size=32
$PY $H runs/fid/h-mlp.jsonl $C --inversion-cache /work/cache/inv-hololens $PF --label renderer=mlp --option renderer=mlp
$PY $H runs/fid/h-bake48.jsonl $C --inversion-cache /work/cache/inv-hololens $PF --label bake_resolution=48 --option bake_resolution=48
$PY $H runs/fid/h-rc48.jsonl $C --inversion-cache /work/cache/inv-hololens $PF --label render_coarse=48 --option render_coarse=48
$PY $H runs/fid/h-crop48.jsonl $C --inversion-cache /work/cache/inv-texture-crop48 $PF --label inversion_crop_size=48 --option inversion_crop_size=48
$PY $H runs/fid/h-crop64.jsonl $C --inversion-cache /work/cache/inv-texture-crop64 $PF --label inversion_crop_size=64 --option inversion_crop_size=64
$PY $H runs/fid/h-tex64.jsonl $C --inversion-cache /work/cache/inv-texture-tex64 $PF --label inversion_texture_res=64 --option inversion_texture_res=64
$PY $H runs/fid/h-tex16.jsonl $C --inversion-cache /work/cache/inv-texture-tex16 $PF --label inversion_texture_res=16 --option inversion_texture_res=16
$PY $H runs/fid/h-it16.jsonl $C --inversion-cache /work/cache/inv-texture-it16 $PF --label inversion_iters=16 --option inversion_iters=16
$PY $H runs/fid/h-texit60.jsonl $C --inversion-cache /work/cache/inv-texture-texit60 $PF --label inversion_texture_iters=60 --option inversion_texture_iters=60
$PY $H runs/fid/h-tex8.jsonl $C --inversion-cache /work/cache/inv-texture-tex8 $PF --label inversion_texture_res=8 --option inversion_texture_res=8
${PYTHON:-python} scripts/render_fidelity.py --report runs/fid/h-*.jsonl

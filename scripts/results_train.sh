#!/usr/bin/env bash
# Reproduces the Nerfel training figures of docs/results.md (issue 4):
#   1. the equal-wall-time sweep that chose the `cpu` preset (HoloLens mined set);
#   2. `cpu`-preset training on a synthetic room and on HoloLens (val PSNR over time,
#      Nerfel vs planar patches overall and > 20 deg, footprint, it/s, strip PNGs);
#   3. the `paper` preset against `cpu` at equal wall time on HoloLens.
# Usage: bash scripts/results_train.sh [DATA_DIR] [OUT_DIR] [MINUTES] [SWEEP_SECONDS]
# Timings are wall-clock on whatever else the machine runs: record `uptime` beside them.
set -euo pipefail
DATA=${1:-../shared/data}
OUT=${2:-runs/train}
MINUTES=${3:-8}
SWEEP_SECONDS=${4:-90}
NERFELS=${NERFELS:-.venv/bin/nerfels}
PY=${PY:-.venv/bin/python}
mkdir -p "$OUT"
uptime

# Mined sets (cached by config hash; ~3.5 min for HoloLens).
"$NERFELS" mine "$DATA/hololens-000" --out "$OUT/holo" --quiet

# 1. Sweep: each candidate trains SWEEP_SECONDS (90 in docs/results.md) on one torch
#    thread, back to back, same seed and mined set, then is validated on the same 48
#    held-out crops (SWEEP_VAL_CROPS).  Results: $OUT/sweep-holo.json.
SWEEP_VAL_CROPS=${SWEEP_VAL_CROPS:-48} "$PY" - "$OUT/holo" "$SWEEP_SECONDS" "$OUT/sweep-holo.json" \
  w128d4-c32f32inc-b1024,w128d4-c32f16-b1024,w128d4-c32-b1024,w64d4-c32-b1024,w64d4-c16f16inc-b1024,w64d4-c32-b512 <<'PYEOF'
"""Equal-wall-time sweep of CPU decoder/sampler sizes on one mined set (see scripts/results_train.sh)."""
import json, os, sys, time
import numpy as np, torch
from nerfels.mining import MinedSet
from nerfels.render import DecoderConfig, RenderConfig
from nerfels.train import AutoDecoder, RaySet, TrainConfig, fit, validate, validation_rows

mined_path, seconds, out = sys.argv[1], float(sys.argv[2]), sys.argv[3]
names = sys.argv[4].split(",") if len(sys.argv) > 4 and sys.argv[4] else None
torch.set_num_threads(1)
D = DecoderConfig
CANDIDATES = {
    "w128d4-c32f32inc-b1024": (D(), RenderConfig(n_coarse=32, n_fine=32), 1024),
    "w128d4-c32f16-b1024": (D(), RenderConfig(n_coarse=32, n_fine=16, fine_includes_coarse=False), 1024),
    "w128d4-c32-b1024": (D(), RenderConfig(n_coarse=32, n_fine=0), 1024),
    "w64d4-c32-b1024": (D(width=64, view_width=32), RenderConfig(n_coarse=32, n_fine=0), 1024),
    "w64d3-c32-b1024": (D(width=64, depth=3, skips=(1,), view_width=32), RenderConfig(n_coarse=32, n_fine=0), 1024),
    "w64d4-c16f16inc-b1024": (D(width=64, view_width=32), RenderConfig(n_coarse=16, n_fine=16), 1024),
    "w64d4-c32-b512": (D(width=64, view_width=32), RenderConfig(n_coarse=32, n_fine=0), 512),
    "w128d4-c16-b1024": (D(), RenderConfig(n_coarse=16, n_fine=0), 1024),
}
mined = MinedSet.load(mined_path)
rays = RaySet.from_mined(mined)
rows = validation_rows(mined, int(os.environ.get("SWEEP_VAL_CROPS", 48)), seed=0)
results = json.load(open(out)) if os.path.exists(out) else {}
for name, (dec, ren, batch) in CANDIDATES.items():
    if names and name not in names:
        continue
    cfg = TrainConfig(decoder=dec, render=ren.replace(radius=float(mined.radius)), batch_rays=batch, iters=10**9, seed=0)
    tr = AutoDecoder(cfg, mined.n_nerfels, max_seconds=seconds)
    load0 = os.getloadavg()[0]
    res = fit(tr, rays, max_seconds=seconds, progress=False)
    rep = validate(tr.decoder, tr.codes.detach(), mined, cfg.render, background=cfg.background, rows=rows)
    r = {"iters": res.iterations, "seconds": round(res.seconds, 1), "it_per_s": round(res.iterations / res.seconds, 3),
         "val_psnr": round(rep.val_psnr, 3), "val_psnr_wide": round(rep.nerfel_wide.psnr_masked, 3),
         "planar_psnr": round(rep.planar.psnr_masked, 3), "planar_psnr_wide": round(rep.planar_wide.psnr_masked, 3),
         "train_batch_psnr": round(res.last.psnr, 3), "loadavg_start": round(load0, 2), "loadavg_end": round(os.getloadavg()[0], 2),
         "params": sum(p.numel() for p in tr.decoder.parameters())}
    results[name] = r
    print(name, r, flush=True)
    json.dump(results, open(out, "w"), indent=1)
PYEOF

# 2. HoloLens, cpu preset, MINUTES of training (docs/results.md: 8, while a paper-preset
#    job ran beside it for the first ~12 minutes), then the synthetic room (6 minutes).
"$NERFELS" train "$DATA/hololens-000" --overwrite --mined "$OUT/holo.npz" --out "$OUT/holo-cpu/model.pt" --preset cpu \
  --minutes "$MINUTES" --val-minutes 2 --val-crops 48 --final-val-crops 256 --quiet &
wait
# cpu vs paper at equal wall time, measured directly (the paper preset's periodic and
# final crop validation alone would take hours on a CPU): both presets train 240 s at
# the same time, scored on the same 512 held-out rays (PSNR of the composited colour).
for preset in cpu paper; do
  "$PY" - "$OUT/holo" "$preset" 240 "$OUT/eqtime-$preset.json" <<'PYEOF' &
"""cpu vs paper preset at equal wall time: PSNR on 512 fixed held-out rays (see scripts/results_train.sh)."""
import json, os, sys, time
import numpy as np, torch
from nerfels.mining import MinedSet
from nerfels.render import render_rays
from nerfels.train import AutoDecoder, RaySet, TrainConfig, fit
from nerfels.train.autodecoder import draw_batch

mined_path, preset, seconds, out = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
torch.set_num_threads(1)
mined = MinedSet.load(mined_path)
rays = RaySet.from_mined(mined)
val = RaySet.from_mined(mined, np.flatnonzero(mined.is_val))
batch = draw_batch(val, 512, torch.Generator().manual_seed(123))  # the same rays for every preset
cfg = TrainConfig.preset(preset, iters=10**9, seed=0)
cfg = cfg.replace(render=cfg.render.replace(radius=float(mined.radius)))
tr = AutoDecoder(cfg, mined.n_nerfels, max_seconds=seconds)

def held_out_psnr():
    tr.decoder.eval()
    with torch.no_grad():
        o = render_rays(tr.decoder, tr.codes[batch.nerfel], batch.o, batch.d, cfg.render).final
    tr.decoder.train()
    target = torch.where(batch.inside[:, None], batch.rgb, torch.full_like(batch.rgb, cfg.background))
    pred = o.rgb + (1 - o.alpha[:, None]) * cfg.background
    return float(-10 * torch.log10(((pred - target) ** 2).mean()))

curve = [(0, 0.0, held_out_psnr())]
marks = [seconds * 0.5]
def obs(t, s):
    if marks and t.seconds >= marks[0]:
        marks.pop(0)
        curve.append((t.iteration, round(t.seconds, 1), held_out_psnr()))
res = fit(tr, rays, max_seconds=seconds, observers=[obs], progress=False)
curve.append((tr.iteration, round(tr.seconds, 1), held_out_psnr()))
r = {"preset": preset, "iters": tr.iteration, "seconds": round(tr.seconds, 1), "s_per_it": round(tr.seconds / tr.iteration, 3),
     "held_out_ray_psnr_curve": curve, "loadavg": os.getloadavg()[0]}
print(r)
json.dump(r, open(out, "w"), indent=1)
PYEOF
done
wait
# The documented model (and the demo's, assets/demo) is trained on the 320x240 render;
# never substitute the 640x480 evaluation scene of results_pnp.sh.
SYNTH="$OUT/synth-s0"
[ -f "$SYNTH/scene.json" ] || "$NERFELS" synth "$SYNTH" --seed 0 --width 320 --height 240 --workers 1 --quiet
"$NERFELS" mine "$SYNTH" --out "$OUT/synth" --quiet
"$NERFELS" train "$SYNTH" --overwrite --mined "$OUT/synth.npz" --out "$OUT/synth-cpu/model.pt" --preset cpu \
  --minutes "${MINUTES_SYNTH:-6}" --val-minutes 2 --val-crops 48 --final-val-crops 256 --quiet
uptime

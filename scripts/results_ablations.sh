#!/usr/bin/env bash
# Reproduces docs/results.md §5 (issue 7, "Ablations"; paper section 6.3):
#   1. photometric-only joint optimisation (reprojection=false) vs the full joint, from
#      the PnP pose (initial errors < 0.25 m) and from the PnP pose moved by 0.6 m / 5 deg
#      (initial errors > 0.5 m), HoloLens, SIFT, the `nerfels` method;
#   2. the naive colour baseline vs Nerfels in the same two initial-error bins;
#   3. Nerfels with known codes and canonical poses (`nerfels-known`) vs planar patches on
#      40-60% overlap pairs (redkitchen within the model's 250 training frames, and the
#      synthetic room), cumulative error curves, and observed | Nerfel | planar patch
#      renders at the ground-truth query pose (docs/figures/ablation-patches.png).
# Usage: bash scripts/results_ablations.sh [DATA_DIR] [OUT_DIR] [N1] [N3]
#   N1: HoloLens pairs per cell of ablations 1-2 (12 in the docs), N3: pairs per scene of
#   ablation 3 (20 redkitchen; the synthetic room gets N3 - 5).  One process, one torch
#   thread throughout (the machine is shared); runs resume where they stopped.
# Models (not in git; scripts/results_train.sh and docs/results.md section 2 make them):
#   runs/train/holo-cpu/model.pt, runs/train/kitchen-cpu/model.pt, runs/train/synth-cpu/model.pt
#   (its scene: runs/train/synth-s0 = `nerfels synth DIR --seed 0 --width 320 --height 240`).
set -euo pipefail
DATA=${1:-../shared/data}
OUT=${2:-runs/ablations}
N1=${3:-12}
N3=${4:-20}
NERFELS=${NERFELS:-.venv/bin/nerfels}
PY=${PY:-.venv/bin/python}
FIG=${FIG:-docs/figures}
HOLO_MODEL=runs/train/holo-cpu/model.pt
KITCHEN_MODEL=runs/train/kitchen-cpu/model.pt
SYNTH_MODEL=runs/train/synth-cpu/model.pt
SYNTH=runs/train/synth-s0
EVAL=(--features sift --threads 1 --workers 1 --no-progress)
mkdir -p "$OUT/pairs" "$FIG"
uptime

# ---- pairs ---------------------------------------------------------------------------
# Ablations 1-2: the first N1 pairs of the PnP baseline's 120 HoloLens pairs (40-80%
# overlap, scripts/results_pnp.sh) on which SIFT PnP succeeded.
HOLO_PAIRS=runs/results/pairs/hololens-000.csv
[ -f "$HOLO_PAIRS" ] || "$NERFELS" pairs "$DATA/hololens-000" --stride 1 --max-pairs 120 --seed 0 --out "$HOLO_PAIRS"
"$NERFELS" eval "$DATA/hololens-000" --pairs "$HOLO_PAIRS" --method pnp "${EVAL[@]}" --out "$OUT/holo-pnp-all"
# Ablation 3: 40-60% overlap; redkitchen pairs inside the first 250 frames (the model's
# training frames, `nerfels train --max-frames 250`), so that the known codes exist.
[ -f "$OUT/pairs/kitchen-40-60-all.csv" ] || "$NERFELS" pairs "$DATA/7scenes-redkitchen" --stride 5 \
  --min-overlap 0.4 --max-overlap 0.6 --out "$OUT/pairs/kitchen-40-60-all.csv"
[ -f "$OUT/pairs/synth-40-60-all.csv" ] || "$NERFELS" pairs "$SYNTH" --stride 1 \
  --min-overlap 0.4 --max-overlap 0.6 --out "$OUT/pairs/synth-40-60-all.csv"
"$PY" - "$OUT" "$N1" "$N3" "$DATA" <<'PYEOF'
"""The pair subsets (deterministic: file order for HoloLens, a seeded draw otherwise)."""
import json, sys
import numpy as np
from nerfels.data.pairs import read_pairs_csv, write_pairs_csv
from nerfels.data.readers import open_sequence

out, n1, n3, data = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
pnp = json.load(open(f"{out}/holo-pnp-all/results.json"))
ok = {(p["ref"], p["query"]) for p in pnp["pairs"] if p["status"] == "ok"}
holo = [p for p in read_pairs_csv("runs/results/pairs/hololens-000.csv") if (p.ref, p.query) in ok][:n1]
write_pairs_csv(f"{out}/pairs/holo-ok.csv", holo)
first250 = set(open_sequence(f"{data}/7scenes-redkitchen").names[:250])
for name, keep, n in (("kitchen", lambda p: p.ref in first250 and p.query in first250, n3),
                      ("synth", lambda p: True, n3 - 5)):
    cand = [p for p in read_pairs_csv(f"{out}/pairs/{name}-40-60-all.csv") if keep(p)]
    idx = np.sort(np.random.default_rng(0).choice(len(cand), size=min(n, len(cand)), replace=False))
    write_pairs_csv(f"{out}/pairs/{name}-40-60.csv", [cand[i] for i in idx])
    print(f"{name}: {len(idx)} of {len(cand)} pairs with 40-60% overlap")
print(f"holo: {len(holo)} PnP-ok pairs of {len(pnp['pairs'])}")
PYEOF

# ---- ablation 3: known Nerfels vs planar patches on 40-60% overlap ------------------------
run3() {  # scene dataset model
  local s=$1 ds=$2 model=$3 p="$OUT/pairs/$1-40-60.csv"
  "$NERFELS" eval "$ds" --pairs "$p" --method pnp "${EVAL[@]}" --out "$OUT/abl3/$s-pnp"
  "$NERFELS" eval "$ds" --pairs "$p" --method planar "${EVAL[@]}" --out "$OUT/abl3/$s-planar"
  "$NERFELS" eval "$ds" --pairs "$p" --method nerfels-known --model "$model" "${EVAL[@]}" --out "$OUT/abl3/$s-known"
  "$NERFELS" compare --overwrite "$OUT/abl3/$s-pnp" "$OUT/abl3/$s-planar" "$OUT/abl3/$s-known" --out "$OUT/abl3/$s-compare"
  cp "$OUT/abl3/$s-compare/curves.png" "$FIG/ablation-known-vs-planar-$s.png"
}
run3 kitchen "$DATA/7scenes-redkitchen" "$KITCHEN_MODEL"
run3 synth "$SYNTH" "$SYNTH_MODEL"

# ---- ablations 1-2: photometric only, colour, from two initial-error bins ---------------
FAR=(--option init_perturb_m=0.6 --option init_perturb_deg=5)
for cell in near far; do
  extra=(); [ "$cell" = far ] && extra=("${FAR[@]}")
  d="$DATA/hololens-000"; p="$OUT/pairs/holo-ok.csv"
  "$NERFELS" eval "$d" --pairs "$p" --method colour "${EVAL[@]}" ${extra[@]+"${extra[@]}"} --out "$OUT/abl12/$cell-colour"
  "$NERFELS" eval "$d" --pairs "$p" --method nerfels --model "$HOLO_MODEL" "${EVAL[@]}" ${extra[@]+"${extra[@]}"} \
    --out "$OUT/abl12/$cell-nerfels"
  "$NERFELS" eval "$d" --pairs "$p" --method nerfels --model "$HOLO_MODEL" "${EVAL[@]}" ${extra[@]+"${extra[@]}"} \
    --no-reprojection --out "$OUT/abl12/$cell-nerfels-photo"
done

# ---- ablation 3b: the same redkitchen pairs, photometric term only ---------------------------
# With the reprojection term the pose hardly leaves PnP (section 3 of the docs); alone, the
# photometric term shows which patch model pulls the pose the right way.
K3=(--pairs "$OUT/pairs/kitchen-40-60.csv" "${EVAL[@]}" --no-reprojection)
"$NERFELS" eval "$DATA/7scenes-redkitchen" --method planar "${K3[@]}" --out "$OUT/abl3/kitchen-planar-photo"
"$NERFELS" eval "$DATA/7scenes-redkitchen" --method nerfels-known --model "$KITCHEN_MODEL" "${K3[@]}" \
  --out "$OUT/abl3/kitchen-known-photo"
"$NERFELS" compare --overwrite "$OUT/abl3/kitchen-pnp" "$OUT/abl3/kitchen-planar-photo" "$OUT/abl3/kitchen-known-photo" \
  --out "$OUT/abl3/kitchen-photo-compare"
cp "$OUT/abl3/kitchen-photo-compare/curves.png" "$FIG/ablation-known-vs-planar-kitchen-photo.png"

# ---- ablation 1b: photometric only with simulated Nerfels, from the PnP pose ------------------
# The exact coloured point clouds of the reference depth (the `simulated` method): is it the
# objective or the undertrained decoder that pulls the photometric-only pose away?
"$NERFELS" eval "$DATA/hololens-000" --pairs "$OUT/pairs/holo-ok.csv" --method simulated "${EVAL[@]}" \
  --no-reprojection --out "$OUT/abl12/near-simulated-photo"

# ---- tables and figures ----------------------------------------------------------------
# Ablations 1-2: per initial-error bin and method, $OUT/abl12/{table.md,summary.json} and
# docs/figures/ablation-photometric-colour.png.
"$PY" - "$OUT" "$FIG" <<'PYEOF'
"""Tables (markdown, JSON) and the figure of ablations 1-2 (see scripts/results_ablations.sh)."""
import json, sys
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

out, fig_dir = Path(sys.argv[1]), Path(sys.argv[2])
FAIL_M = 0.25  # a refinement "fails" when it ends farther than the paper's smallest cut-off
BINS = {"near": ("< 0.25 m", lambda t0: t0 < 0.25), "far": ("> 0.5 m", lambda t0: t0 > 0.5)}
METHODS = [("pnp", "PnP (unperturbed)"), ("colour", "colour (joint)"), ("nerfels", "Nerfels (joint)"),
           ("nerfels-photo", "Nerfels, photometric only"), ("simulated-photo", "simulated Nerfels, photometric only")]


def records(path):
    return {(p["ref"], p["query"]): p for p in json.load(open(path / "results.json"))["pairs"]}


pnp = records(out / "holo-pnp-all")
rows, curves = [], {}
for cell, (label, in_bin) in BINS.items():
    runs = {m: records(out / "abl12" / f"{cell}-{m}") for m, _ in METHODS[1:] if (out / "abl12" / f"{cell}-{m}").exists()}
    if not runs:
        continue
    ref_run = runs.get("nerfels") or next(iter(runs.values()))
    # The bin: pairs whose initial (possibly perturbed) error lies in it, for every method.
    keys = [k for k, p in ref_run.items() if p.get("t_err_init_m") is not None and in_bin(p["t_err_init_m"])]
    keys = [k for k in keys if all(k in r for r in runs.values())]
    runs = {"pnp": pnp, **runs}
    for m, name in METHODS:
        if m not in runs:
            continue
        recs = [runs[m][k] for k in keys]
        t = np.array([np.inf if p["t_err_m"] is None else p["t_err_m"] for p in recs])
        r = np.array([np.inf if p["r_err_deg"] is None else p["r_err_deg"] for p in recs])
        t0 = np.array([ref_run[k]["t_err_init_m"] for k in keys])
        r0 = np.array([ref_run[k]["r_err_init_deg"] for k in keys])
        if m == "pnp":  # the unperturbed baseline starts and ends at its own pose
            t0, r0 = t, r
        fb = sum(1 for p in recs if (p.get("extras") or {}).get("refine", {}).get("status") == "fallback")
        ok = np.isfinite(t)
        rows.append({
            "bin": label, "cell": cell, "method": name, "n": len(keys),
            "init_median_t_m": float(np.median(t0)), "init_median_r_deg": float(np.median(r0)),
            "median_t_m": float(np.median(t)), "median_r_deg": float(np.median(r)),
            "mean_t_below_0.25_m": float(t[t < 0.25].mean()) if (t < 0.25).any() else None,
            "mean_r_below_0.25_deg": float(r[t < 0.25].mean()) if (t < 0.25).any() else None,
            "failed": int((~ok | (t > FAIL_M)).sum()), "method_failed": int((~ok).sum()),
            "improved_t": int((t < t0).sum()) if m != "pnp" else None, "fallback": fb,
        })
        curves[(cell, name)] = (t0, t)

(out / "abl12" / "summary.json").write_text(json.dumps(rows, indent=1))
f = lambda x, d=3: "–" if x is None else f"{x:.{d}f}"
lines = ["| initial error | method | pairs | initial median t (m) / R (°) | final median t (m) / R (°) | "
         "mean t / R of pairs < 0.25 m | failed (> 0.25 m) | better t than init |", "|" + "---|" * 8]
for w in rows:
    lines.append(f"| {w['bin']} | {w['method']} | {w['n']} | {f(w['init_median_t_m'])} / {f(w['init_median_r_deg'], 2)} | "
                 f"{f(w['median_t_m'])} / {f(w['median_r_deg'], 2)} | {f(w['mean_t_below_0.25_m'])} / "
                 f"{f(w['mean_r_below_0.25_deg'], 2)} | {w['failed']} of {w['n']} | "
                 f"{'–' if w['improved_t'] is None else w['improved_t']} |")
(out / "abl12" / "table.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))

fig = Figure(figsize=(12, 9), dpi=100)
FigureCanvasAgg(fig)
axes = fig.subplots(2, 2)
for j, cell in enumerate(BINS):
    ax_c, ax_s = axes[0, j], axes[1, j]
    for (c, name), (t0, t) in curves.items():
        if c != cell:
            continue
        x = np.sort(t[np.isfinite(t)])
        y = np.arange(1, len(x) + 1) / len(t)
        (line,) = ax_c.step(np.r_[0, x, 2.0], np.r_[0, y, y[-1] if len(y) else 0], where="post", label=name)
        if not name.startswith("PnP"):
            ax_s.scatter(t0, np.minimum(t, 5.0), s=18, color=line.get_color(), label=name)
    ax_c.set(xscale="symlog", xlim=(0, 2.0), ylim=(0, 1.02), xlabel="final translation error (m)",
             ylabel="fraction of pairs", title=f"initial error {BINS[cell][0]}: cumulative final error")
    ax_c.set_xscale("symlog", linthresh=0.01)
    for cut in (0.25, 0.5, 1.0):
        ax_c.axvline(cut, color="0.7", lw=0.8, ls="--")
    lo = 0.002
    ax_s.plot([lo, 5], [lo, 5], color="0.6", lw=0.8, ls="--")
    ax_s.set(xscale="log", yscale="log", xlim=(lo, 2), ylim=(lo, 5), xlabel="initial translation error (m)",
             ylabel="final translation error (m)", title=f"initial error {BINS[cell][0]}: per pair")
    for ax in (ax_c, ax_s):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small", loc="lower right" if ax is ax_c else "upper left")
fig.tight_layout()
fig.savefig(fig_dir / "ablation-photometric-colour.png", format="png")
print("wrote", out / "abl12" / "table.md", fig_dir / "ablation-photometric-colour.png")
PYEOF
# Ablation 3: the patches nerfels-known selected, rendered at the true query pose:
# $OUT/abl3/patches.json (PSNRs) and docs/figures/ablation-patches.png.
"$PY" - "$OUT" "$FIG" "$DATA" <<'PYEOF'
"""Observed | Nerfel | planar renders at the ground-truth query pose of the Nerfels that
``nerfels-known`` selected on the ablation-3 pairs, and their PSNRs (scripts/results_ablations.sh)."""
import json, sys
from pathlib import Path

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from nerfels.data.readers import open_sequence
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.numpy_ops import invert_pose, relative_pose
from nerfels.solve.nerfel_patches import NerfelPatches
from nerfels.solve.patches import image_tensor, sample_bilinear
from nerfels.train import load_model

torch.set_num_threads(1)
out, fig_dir, data = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
SIZE = 40  # query pixels per side of a displayed patch
SCENES = {"kitchen": (f"{data}/7scenes-redkitchen", "runs/train/kitchen-cpu/model.pt"),
          "synth": ("runs/train/synth-s0", "runs/train/synth-cpu/model.pt")}


def psnr(a, b, m):
    if m.sum() == 0:
        return float("nan")
    return float(-10 * np.log10(((a - b) ** 2).sum(-1)[m].mean() / 3 + 1e-12))


def planar_colours(ref, K_ref, T_ref_query, uv, K_q, z_plane, centre, radius):
    """Colours ``[S, 3]`` the planar model gives the query pixels ``uv [S, 2]``: each pixel's ray
    (query camera) meets the plane z = z_plane of the reference camera (fronto-parallel through
    the keypoint, as PlanarPatches assumes) and takes the reference colour there; ``mask [S]``
    where that point is in the reference image, in front, and inside the Nerfel's sphere (the
    same support as the Nerfel)."""
    d_q = np.c_[(uv[:, 0] - K_q[0, 2]) / K_q[0, 0], (uv[:, 1] - K_q[1, 2]) / K_q[1, 1], np.ones(len(uv))]
    R, o = T_ref_query[:3, :3], T_ref_query[:3, 3]
    d = d_q @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (z_plane - o[2]) / d[:, 2]
    X = o + s[:, None] * d
    uv_ref = np.c_[K_ref[0, 0] * X[:, 0] / X[:, 2] + K_ref[0, 2], K_ref[1, 1] * X[:, 1] / X[:, 2] + K_ref[1, 2]]
    ok = (s > 0) & np.isfinite(uv_ref).all(1) & (np.linalg.norm(X - centre, axis=1) < radius)
    uv_ref = np.where(ok[:, None], uv_ref, 0.0)
    col, inside = sample_bilinear(image_tensor(ref.rgb).double(), torch.from_numpy(uv_ref)[None])
    return col[0].numpy(), ok & inside[0].numpy(), uv_ref


patches, stats = [], {}
for scene, (ds, model_path) in SCENES.items():
    res_path = out / "abl3" / f"{scene}-known" / "results.json"
    if not res_path.exists():
        continue
    seq, model = open_sequence(ds), load_model(model_path)
    render = model.render_config.replace(density_noise_std=0.0)
    stats[scene] = {"nerfel": [], "planar": [], "nerfel32": [], "planar32": []}
    for rec in json.load(open(res_path))["pairs"]:
        idx = (rec.get("extras") or {}).get("nerfel_index") or []
        if rec["status"] != "ok" or not idx:
            continue
        ref, query = seq[rec["ref"]], seq[rec["query"]]
        T_gt = relative_pose(ref.T_world_cam, query.T_world_cam)
        cam_q = PinholeCamera.from_K(query.K, query.width, query.height)
        T_rn = torch.from_numpy(invert_pose(ref.T_world_cam) @ model.T_world_nerfel[idx].numpy())
        try:
            pm = NerfelPatches(model.decoder, model.codes[idx], T_rn, T_gt, cam_q, render, patch_size=SIZE,
                               background=float(model.config.background))
        except ValueError:  # a sphere behind the query camera at the true pose: nothing to show
            continue
        with torch.no_grad():
            pred = pm.predict(torch.from_numpy(T_gt))
        obs, inside = sample_bilinear(image_tensor(query.rgb).double(), pred.uv)
        for p, i in enumerate(idx):
            uv = pred.uv[p].numpy()
            c = T_rn[p, :3, 3].numpy()
            pl, pl_mask, uv_ref = planar_colours(ref, ref.K, invert_pose(T_gt), uv, query.K, c[2], c, model.radius)
            xy_c = ref.K[:2, :2] @ (c[:2] / c[2]) + ref.K[:2, 2]  # the Nerfel centre in the reference image
            nf, nf_mask = pred.colour[p].numpy(), pred.mask[p].numpy()
            ob = obs[p].numpy()
            common = nf_mask & pl_mask & inside[p].numpy()
            if common.sum() < 50:
                continue
            ps_n, ps_p = psnr(nf, ob, common), psnr(pl, ob, common)
            stats[scene]["nerfel"].append(ps_n)
            stats[scene]["planar"].append(ps_p)
            # The planar method's own support: its 32 x 32 reference-pixel patch around the keypoint.
            small = common & (np.abs(uv_ref - xy_c).max(1) <= 16)
            if small.sum() >= 20:
                stats[scene]["nerfel32"].append(psnr(nf, ob, small))
                stats[scene]["planar32"].append(psnr(pl, ob, small))
            patches.append({"scene": scene, "pair": f"{rec['ref']}->{rec['query']}", "nerfel": int(i),
                            "psnr_nerfel": ps_n, "psnr_planar": ps_p, "rot_deg": rec.get("r_err_deg"),
                            "img": [x.reshape(SIZE, SIZE, -1) for x in (ob, nf, pl)],
                            "mask": [m.reshape(SIZE, SIZE) for m in (inside[p].numpy(), nf_mask, pl_mask)]})

mean = lambda v: float(np.mean(v)) if v else None
summary = {s: {"patches": len(v["nerfel"]), "mean_psnr_nerfel": mean(v["nerfel"]), "mean_psnr_planar": mean(v["planar"]),
               "nerfel_better": int(np.sum(np.array(v["nerfel"]) > np.array(v["planar"]))),
               "patches_32px": len(v["nerfel32"]), "mean_psnr_nerfel_32px": mean(v["nerfel32"]),
               "mean_psnr_planar_32px": mean(v["planar32"]),
               "nerfel_better_32px": int(np.sum(np.array(v["nerfel32"]) > np.array(v["planar32"])))}
           for s, v in stats.items()}
(out / "abl3" / "patches.json").write_text(json.dumps(
    {"summary": summary, "patches": [{k: v for k, v in p.items() if k not in ("img", "mask")} for p in patches]}, indent=1))
print(json.dumps(summary, indent=1))

# Where planar distorts most (largest Nerfel - planar PSNR), then the typical (median) ones.
order = sorted(patches, key=lambda p: p["psnr_planar"] - p["psnr_nerfel"])
show = order[:5] + sorted(order[5:], key=lambda p: abs(p["psnr_nerfel"] - p["psnr_planar"]))[:3]
fig = Figure(figsize=(7.5, 2.4 * len(show)), dpi=100)
FigureCanvasAgg(fig)
axes = fig.subplots(len(show), 3, squeeze=False)
for row, p in zip(axes, show):
    titles = ["observed (query, GT pose)", f"Nerfel {p['psnr_nerfel']:.1f} dB", f"planar {p['psnr_planar']:.1f} dB"]
    for ax, im, m, t in zip(row, p["img"], p["mask"], titles):
        ax.imshow(np.where(m[..., None], np.clip(im, 0, 1), 0.5), interpolation="nearest")
        ax.set_title(t, fontsize=9)
        ax.set_xticks([]), ax.set_yticks([])
    row[0].set_ylabel(f"{p['scene']} {p['pair']}\nNerfel #{p['nerfel']}", fontsize=8)
fig.suptitle("Ablation 3: known Nerfels vs fronto-parallel planar patches at the ground-truth query pose\n"
             "(grey: outside the Nerfel's rendered mask / the plane's part inside the sphere; PSNR over both)",
             fontsize=9)
fig.tight_layout(rect=(0, 0, 1, 1 - 0.5 / len(show)))
fig.savefig(fig_dir / "ablation-patches.png", format="png")
print("wrote", fig_dir / "ablation-patches.png")
PYEOF
uptime

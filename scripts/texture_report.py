"""Textured models side by side on one mined set's crops (docs/results.md §3.79).

For each model: its texture side, the masked PSNR of the held-out crops rendered from their
training Nerfel's code and texture (``nerfels.train.validate``, the same ``--val-crops`` rows,
seed 0, as ``nerfels train``'s final report), per baseline bin, the masked PSNR of as many
training crops (``nerfels train``'s train PSNR: seed 1), the gap between the two, the textures'
roughness (``render.texture.texture_roughness``) and how many training pixels land on each
texel (the bilinear splat weight of the training crops' in-sphere pixels, as in
``textures_from_crops``: a texel with under one pixel's weight is fitted from less than one
observation).  One JSON object per model in OUT.json and a Markdown table on stdout.

    python scripts/texture_report.py /work/runs18/tex/holo.mined.npz OUT.json \
      assets/models/hololens-000/model.pt /work/runs18/tex/ctrl/model.pt runs/t18/tex31/model.pt \
      [--labels shipped,control,tex31] [--val-crops 512]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch


def texel_coverage(mined, R: int) -> dict:
    """Median training-pixel weight per texel and the share of texels under one pixel, over
    the texels of Nerfels with any training pixel (the splat of ``textures_from_crops``)."""
    from nerfels.render.crops import crop_surface_points
    from nerfels.render.texture import splat_texture

    rows = np.flatnonzero(~np.asarray(mined.is_val))
    per = {}
    for row in rows:
        pts, m = crop_surface_points(mined.depth[row], mined.mask[row], mined.K_crop[row])
        if not m.any():
            continue
        T = np.asarray(mined.T_nerfel_cam[row], np.float64)
        xy = (pts @ T[:3, :3].T + T[:3, 3])[:, :2] / float(mined.radius)
        per.setdefault(int(mined.nerfel_index[row]), []).append(xy)
    tots = []
    for xys in per.values():
        xy = torch.as_tensor(np.concatenate(xys))
        _, tot = splat_texture(xy, torch.ones(len(xy), 1, dtype=torch.float64), R)
        tots.append(tot.reshape(-1))
    t = torch.cat(tots)
    return {"texels": int(t.numel()), "median_pixels_per_texel": float(t.median()),
            "share_under_one_pixel": float((t < 1).double().mean()), "share_empty": float((t < 1e-3).double().mean())}


def score(model, mined, val_crops: int) -> dict:
    """Held-out and training PSNR (masked) of a loaded model, ``nerfels train``'s rows:
    ``val_crops`` held-out crops (seed 0), as many training crops (seed 1)."""
    from nerfels.train import validate, validation_rows
    from nerfels.train.autodecoder import render_crops
    from nerfels.train.validate import psnr_from_mse

    cfg = model.config
    rows = validation_rows(mined, val_crops, seed=0)
    rep = validate(model.decoder, model.latents, mined, cfg.render, background=cfg.background, rows=rows)
    train_rows = np.flatnonzero(~np.asarray(mined.is_val))
    if len(train_rows) > len(rows):  # as nerfels train's _train_psnr: as many training crops, seed 1
        train_rows = np.sort(np.random.default_rng(1).choice(train_rows, size=len(rows), replace=False))
    rgb, alpha, _ = render_crops(model.decoder, model.latents, mined.K_crop[train_rows], mined.T_nerfel_cam[train_rows],
                                 mined.nerfel_index[train_rows], mined.crop_size, cfg.render)
    pred = (rgb + (1 - alpha[..., None]) * cfg.background).numpy()
    m = mined.mask[train_rows]
    train = psnr_from_mse(float(((pred - mined.rgb[train_rows] / 255.0) ** 2)[m].mean()))
    return {"val_psnr": float(rep.val_psnr), "planar_psnr": float(rep.planar.psnr_masked), "train_psnr": float(train),
            "gap_db": float(train - rep.val_psnr), "n_val": int(len(rows)), "n_train": int(len(train_rows)),
            "by_baseline": [{"lo_deg": b["lo_deg"], "hi_deg": b["hi_deg"], "n": b["n_crops"],
                             "nerfel": b["nerfel_psnr_masked"], "planar": b["planar_psnr_masked"]}
                            for b in rep.by_baseline]}


def report(path: str, mined, val_crops: int) -> dict:
    from nerfels.render.texture import texture_roughness
    from nerfels.train import load_model

    model = load_model(path)
    cfg = model.config
    R = int(cfg.decoder.texture_res)
    return {"model": str(path), "iteration": int(model.iteration), "texture_res": R,
            "texture_smooth": float(getattr(cfg, "texture_smooth", 0.0)), **score(model, mined, val_crops),
            "roughness": float(texture_roughness(model.textures)) if model.textures is not None else None,
            "coverage": texel_coverage(mined, R) if R else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mined")
    ap.add_argument("out")
    ap.add_argument("models", nargs="+")
    ap.add_argument("--labels", default=None, help="comma-separated names, one per model")
    ap.add_argument("--val-crops", type=int, default=512)
    args = ap.parse_args(argv)
    from nerfels.mining import MinedSet

    torch.set_num_threads(1)
    labels = args.labels.split(",") if args.labels else [Path(m).parent.name for m in args.models]
    if len(labels) != len(args.models):
        print("--labels: one name per model", file=sys.stderr)
        return 1
    mined = MinedSet.load(args.mined)
    rows = []
    for label, path in zip(labels, args.models):
        r = {"label": label, **report(path, mined, args.val_crops)}
        rows.append(r)
        print(json.dumps({k: r[k] for k in ("label", "texture_res", "val_psnr", "train_psnr")}), file=sys.stderr)
    Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")
    bins = [f"{b['lo_deg']:g}-{b['hi_deg']:g}" for b in rows[0]["by_baseline"]]
    print("| model | R | steps | val PSNR | train PSNR | gap | " + " | ".join(bins)
          + " | roughness | training px per texel (median) | texels < 1 px |")
    print("|---" * (9 + len(bins)) + "|")
    for r in rows:
        c = r["coverage"] or {}
        print(f"| {r['label']} | {r['texture_res']} | {r['iteration']} | {r['val_psnr']:.2f} | {r['train_psnr']:.2f} | "
              f"{r['gap_db']:.2f} | " + " | ".join(f"{b['nerfel']:.2f}" for b in r["by_baseline"])
              + f" | {r['roughness']:.1f} | {c.get('median_pixels_per_texel', float('nan')):.1f} | "
              f"{100 * c.get('share_under_one_pixel', float('nan')):.0f}% |")
    print(f"(val: {rows[0]['n_val']} held-out crops; train: {rows[0]['n_train']} training crops; planar "
          f"{rows[0]['planar_psnr']:.2f} dB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What a finer texture can give with the rest of a model held fixed (docs/results.md §3.79).

A trained textured model's decoder and codes are frozen; its textures are resampled to each side
``R`` (``render.texture.resample_texture``: exact where ``R - 1`` is a multiple of the old side
minus one) and fitted alone to the training crops, ``--steps`` Adam steps of ``--rays`` rays at a
constant rate ``--lr`` (logit units), the training loss of ``nerfels train`` (colour, opacity and
depth terms, density noise; only the colour term reaches a texture) plus ``--smooth W`` times the
textures' roughness (``texture_roughness``).  Then the held-out and training crops are scored as
``scripts/texture_report.py`` does (512 and 512 crops, seeds 0 and 1).  So the rows differ only in
the texture's side (and weight): whether held-out PSNR rises with ``R`` once the texels are fitted,
and how far the training PSNR runs ahead of it (overfitting).

    python scripts/texture_fit.py MODEL.pt MINED.npz OUT.json --res 16,31,61 [--smooth 0,1e-3] \
      [--steps 150] [--rays 2048] [--lr 0.01] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch


class _CodeHeld(torch.nn.Module):
    """The decoder with its code input detached: the latents ``[code, vec(T)]`` require a
    gradient for ``T``, and without this the backward pass would run through the frozen MLP
    to the code slice (the texture is added to the MLP's logits, so its gradient never needs it)."""

    def __init__(self, inner):
        super().__init__()
        self.inner = inner
        self.config = inner.config

    def forward(self, x, d, code, **kw):
        return self.inner(x, d, code.detach(), **kw)


def fit_textures(model, mined, R: int, *, steps: int, rays_per_step: int, lr: float, smooth: float, seed: int):
    """The model's textures at side ``R`` fitted alone (module docstring); returns them ``[N, R, R, 3]``."""
    from nerfels.render import render_rays
    from nerfels.render.texture import join_latents, resample_texture, texture_roughness
    from nerfels.train.autodecoder import RaySet, coarse_fine_loss, draw_batch, pass_loss

    cfg = model.config
    rays = RaySet.from_mined(mined)
    tex = torch.nn.Parameter(resample_texture(model.textures.detach(), R) if R != model.textures.shape[1]
                             else model.textures.detach().clone())
    opt = torch.optim.Adam([tex], lr=lr)
    g = torch.Generator().manual_seed(seed + 1)
    rg = torch.Generator().manual_seed(seed + 2)
    codes = model.codes.detach()
    decoder = _CodeHeld(model.decoder)
    decoder.inner.train()
    try:
        for _ in range(steps):
            batch = draw_batch(rays, rays_per_step, g)
            out = render_rays(decoder, join_latents(codes, tex), batch.o, batch.d, cfg.render, train=True,
                              generator=rg, code_index=batch.nerfel)
            _, loss = coarse_fine_loss(out, lambda o: pass_loss(o, batch, cfg), cfg.coarse_weight)
            if smooth > 0:
                loss = loss + smooth * texture_roughness(tex)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    finally:
        decoder.inner.eval()
    return tex.detach()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model")
    ap.add_argument("mined")
    ap.add_argument("out")
    ap.add_argument("--res", default="16,31,61")
    ap.add_argument("--smooth", default="0")
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--rays", type=int, default=2048)
    ap.add_argument("--lr", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--val-crops", type=int, default=512)
    args = ap.parse_args(argv)
    from dataclasses import replace

    from nerfels.mining import MinedSet
    from nerfels.render.texture import texture_roughness
    from nerfels.train import load_model

    sys.path.insert(0, str(Path(__file__).parent))
    from texture_report import score

    torch.set_num_threads(1)
    mined = MinedSet.load(args.mined)
    base = load_model(args.model)
    base.decoder.requires_grad_(False)
    rows = []
    for R in (int(r) for r in args.res.split(",")):
        for w in (float(s) for s in args.smooth.split(",")):
            t0 = time.process_time()
            tex = fit_textures(base, mined, R, steps=args.steps, rays_per_step=args.rays, lr=args.lr, smooth=w,
                               seed=args.seed)
            model = replace(base, textures=tex, config=base.config.replace(
                decoder=base.config.decoder.replace(texture_res=R)))
            r = {"texture_res": R, "smooth": w, "steps": args.steps, "rays": args.rays, "lr": args.lr,
                 **score(model, mined, args.val_crops), "roughness": float(texture_roughness(tex)),
                 "cpu_s": round(time.process_time() - t0, 1)}
            rows.append(r)
            print(json.dumps({k: r[k] for k in ("texture_res", "smooth", "val_psnr", "train_psnr", "cpu_s")}),
                  file=sys.stderr)
            Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")
    print("| R | smooth | val PSNR | train PSNR | gap | " + " | ".join(
        f"{b['lo_deg']:g}-{b['hi_deg']:g}" for b in rows[0]["by_baseline"]) + " | roughness |")
    print("|---" * (6 + len(rows[0]["by_baseline"])) + "|")
    for r in rows:
        print(f"| {r['texture_res']} | {r['smooth']:g} | {r['val_psnr']:.2f} | {r['train_psnr']:.2f} | "
              f"{r['gap_db']:.2f} | " + " | ".join(f"{b['nerfel']:.2f}" for b in r["by_baseline"])
              + f" | {r['roughness']:.1f} |")
    print(f"(texture-only fits of {Path(args.model)}: {args.steps} steps of {args.rays} rays at lr {args.lr:g}; "
          f"val {rows[0]['n_val']} held-out crops, train {rows[0]['n_train']} training crops)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

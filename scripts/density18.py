"""Density and render of trained Nerfel models on one mined set's held-out crops (docs/results.md §3.78).

    python scripts/density18.py MINED.npz NAME=MODEL.pt [NAME=MODEL.pt ...] [--crops K] [--out F.json]

For each model, on the same held-out crops (all, or a fixed subset of ``--crops``): the
masked val PSNR (``nerfels.train.validate``, as model.json's ``val_psnr``) and the density
measure (``nerfels.train.validate.density_report``: the spread of the weights along each
inside ray, the expected-depth error, the weights' mean distance from the measured depth,
the weight within 1 cm, alpha on inside and free rays).  The cross-view PSNR
(``nerfels.eval.crossview``: each Nerfel inverted from one held-out view, rendered at
another) is computed here on the same ``--cross-view`` pairs per bin for every model (a
training's own model.json cuts the pairs when its reports run short of time).
With ``--inverted K --inversion-from RESULTS.json`` also the density of the Nerfels the pose
solve uses: each of K held-out crops (a fixed subset) inverted from itself alone with the
inversion config a ``nerfels`` run recorded (``extras.inversion_config`` of its first pair),
measured on that crop's rays with the inverted code and pose.
Prints one markdown table; ``--out`` keeps the figures as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mined")
    p.add_argument("models", nargs="+", metavar="NAME=MODEL.pt")
    p.add_argument("--crops", type=int, default=None, help="a fixed subset of K held-out crops (default: all)")
    p.add_argument("--cross-view", type=int, default=12, metavar="K", help="pairs per baseline bin (0: skip)")
    p.add_argument("--inverted", type=int, default=0, metavar="K", help="held-out crops to invert (0: skip)")
    p.add_argument("--inversion-from", default=None, metavar="RESULTS.json")
    p.add_argument("--inversion-preset", default=None, metavar="NAME",
                   help="invert with this InversionConfig preset instead (e.g. depth: 16 steps of 512 rays)")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)

    import torch

    from nerfels.mining import MinedSet
    from nerfels.train import load_model
    from nerfels.train.validate import density_report, validate, validation_rows

    torch.set_num_threads(1)
    mined = MinedSet.load(args.mined)
    rows = validation_rows(mined, args.crops, seed=0)
    res = {}
    for spec in args.models:
        name, _, path = spec.partition("=")
        model = load_model(path)
        cfg = model.config
        rep = validate(model.decoder, model.latents, mined, cfg.render, background=cfg.background, rows=rows)
        dens = density_report(model.decoder, model.latents, mined, cfg.render, rows)
        cross = None
        if args.cross_view > 0:
            from nerfels.eval.crossview import cross_view_psnr

            cross = list(cross_view_psnr(model, mined, per_bin=args.cross_view)[0].nerfel)[:3]
        inv = None
        if args.inverted > 0:
            inv = inverted_density(model, mined, validation_rows(mined, args.inverted, seed=1), args.inversion_from,
                                   args.inversion_preset)
        res[name] = {"model": path, "inverted": None if inv is None else inv.to_dict(), "iteration": model.iteration, "depth_spread_weight": cfg.depth_spread_weight,
                     "val_psnr": rep.val_psnr, "val_psnr_full": rep.nerfel.psnr_full, "cross_view": cross,
                     "density": dens.to_dict()}
        print(f"{name}: {dens.summary()}", file=sys.stderr)
    print(f"held-out crops: {len(rows)}")
    print("| model | steps | W | val PSNR masked (dB) | cross-view 0–5 / 5–10 / 10–20 (dB) | sd of t (cm) | "
          "abs(E t − z*) (cm) | E abs(t − z*) (cm) | weight within 1 cm | alpha inside / free |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, r in res.items():
        d = r["density"]
        cv = " / ".join("–" if v is None else f"{v:.2f}" for v in (r["cross_view"] or [None] * 3))
        print(f"| {name} | {r['iteration']} | {r['depth_spread_weight']:g} | {r['val_psnr']:.2f} | {cv} | "
              f"{100 * d['sd_median']:.2f} | {100 * d['depth_error_median']:.2f} | {100 * d['w1_median']:.2f} | "
              f"{100 * d['weight_within']:.0f}% | {d['alpha_inside_mean']:.3f} / {d['alpha_free_mean']:.3f} |")
    if args.inverted > 0:
        print(f"\nthe same {args.inverted} held-out crops, each Nerfel inverted from its crop alone (the pose solve's inversion):")
        print("| model | sd of t (cm) | abs(E t − z*) (cm) | E abs(t − z*) (cm) | weight within 1 cm | alpha inside / free |")
        print("|---|---|---|---|---|---|")
        for name, r in res.items():
            d = r["inverted"]
            print(f"| {name} | {100 * d['sd_median']:.2f} | {100 * d['depth_error_median']:.2f} | "
                  f"{100 * d['w1_median']:.2f} | {100 * d['weight_within']:.0f}% | "
                  f"{d['alpha_inside_mean']:.3f} / {d['alpha_free_mean']:.3f} |")
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1))
    return 0


def inverted_density(model, mined, rows, results_json, preset=None):
    """``DensityReport`` of the crops ``rows``, each rendered with the Nerfel inverted from it."""
    import numpy as np
    import torch

    from nerfels.eval.crossview import crop_of
    from nerfels.solve.inversion import InversionConfig, invert_nerfel
    from nerfels.train.autodecoder import RaySet
    from nerfels.train.validate import ray_set_density

    if preset is not None:
        cfg = InversionConfig.preset(preset, crop_size=mined.crop_size)
    else:
        first = json.loads(Path(results_json).read_text())["pairs"][0]
        cfg = InversionConfig(**first["extras"]["inversion_config"])
    latents, T, keep = [], [], []
    for r in rows:
        up = torch.as_tensor(np.asarray(mined.T_world_cam[r], np.float64)[:3, :3].T[:, 1].copy())
        try:
            res = invert_nerfel(model.decoder, crop_of(mined, int(r)), cfg.replace(seed=int(r)), model.render_config,
                                background=float(model.config.background), up_cam=up)
        except ValueError:
            continue
        latents.append(res.latent)
        T.append(np.linalg.inv(res.T_cam_nerfel.numpy()))
        keep.append(int(r))
    keep = np.asarray(keep, np.int64)
    rays = RaySet.from_crops(mined.rgb[keep], mined.depth[keep], mined.mask[keep], mined.K_crop[keep], np.stack(T),
                             np.arange(len(keep)), mined.radius)
    return ray_set_density(model.decoder, torch.stack(latents), rays, model.config.render, n_crops=len(keep))


if __name__ == "__main__":
    sys.exit(main())

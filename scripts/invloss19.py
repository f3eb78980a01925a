"""The inverted Nerfels' geometry under inversion variants (docs/results.md §3.81).

    python scripts/invloss19.py MINED.npz NAME=MODEL.pt [...] --variant V=PRESET[:field=value,...] [...]
        [--inverted 64] [--cross-view 12] [--out F.json]

For each model and each variant (an ``InversionConfig`` preset with field overrides, e.g.
``lean=depth-lean``, ``w2s1=depth-lean:depth_weight=2,depth_spread_weight=1``), on the same
fixed ``--inverted`` held-out crops (``validation_rows(mined, K, seed=1)``, density18's
subset): each Nerfel inverted from its crop alone (the pose solve's inversion, seed = the
crop's row, the up vector from the crop's camera, the training codes given), then

- the density of the inverted Nerfel on that crop's rays (``ray_set_density`` with the
  model's render config, density18's ``--inverted`` measure): median ``|E t - z*|``,
  ``E|t - z*|``, sd of ``t`` over the opaque inside rays, alpha on inside / free rays;
- the reference-view PSNR: the inversion's own final photometric error on the crop's
  inside pixels (after the texture fit), pooled over the crops;
- the cross-view PSNR (``nerfels.eval.crossview.cross_view_psnr`` with the variant's
  config: inverted from one held-out view, rendered at another, ``--cross-view`` pairs per
  baseline bin, the same pairs for every model and variant);
- CPU seconds of the inversions (``time.process_time``).

Prints one markdown table per model; ``--out`` keeps everything as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path


def parse_variant(spec: str):
    """``(name, InversionConfig)`` of ``NAME=PRESET[:field=value,...]`` (values as JSON, else strings)."""
    from nerfels.solve.inversion import InversionConfig

    name, _, rest = spec.partition("=")
    preset, _, fields = rest.partition(":")
    kw = {}
    for item in filter(None, fields.split(",")):
        k, _, v = item.partition("=")
        try:
            kw[k] = json.loads(v)
        except ValueError:
            kw[k] = v
    return name, InversionConfig.preset(preset, **kw)


def inverted(model, mined, rows, cfg):
    """Each crop of ``rows`` inverted alone with ``cfg``: ``(results, kept rows, CPU s)``."""
    import numpy as np
    import torch

    from nerfels.eval.crossview import crop_of
    from nerfels.solve.inversion import invert_nerfel

    results, keep = [], []
    t0 = time.process_time()
    for r in rows:
        up = torch.as_tensor(np.asarray(mined.T_world_cam[r], np.float64)[:3, :3].T[:, 1].copy())
        try:
            res = invert_nerfel(model.decoder, crop_of(mined, int(r)), cfg.replace(seed=int(r)), model.render_config,
                                train_codes=model.codes, background=float(model.config.background), up_cam=up)
        except ValueError:
            continue
        results.append(res)
        keep.append(int(r))
    return results, keep, time.process_time() - t0


def inverted_density(model, mined, results, keep):
    """``DensityReport`` of the crops ``keep``, each rendered on its own rays with the Nerfel
    inverted from it (``results``, as ``inverted`` returns them; the model's render config)."""
    import numpy as np
    import torch

    from nerfels.train.autodecoder import RaySet
    from nerfels.train.validate import ray_set_density

    k = np.asarray(keep, np.int64)
    T = np.stack([np.linalg.inv(r.T_cam_nerfel.numpy()) for r in results])
    rays = RaySet.from_crops(mined.rgb[k], mined.depth[k], mined.mask[k], mined.K_crop[k], T, np.arange(len(k)),
                             mined.radius)
    return ray_set_density(model.decoder, torch.stack([r.latent for r in results]), rays, model.config.render,
                           n_crops=len(k))


def measure(model, mined, rows, cfg, per_bin: int) -> dict:
    """The module docstring's figures of one model under one variant."""
    import numpy as np

    from nerfels.train.validate import psnr_from_mse

    results, keep, cpu = inverted(model, mined, rows, cfg)
    dens = inverted_density(model, mined, results, keep)
    n_in = np.array([r.n_inside for r in results], np.float64)
    mse = np.array([r.photometric_error for r in results], np.float64)
    ref_psnr = psnr_from_mse(float((mse * n_in).sum() / max(n_in.sum(), 1.0)))
    cross, cross_cpu = None, 0.0
    if per_bin > 0:
        from nerfels.eval.crossview import cross_view_psnr

        t0 = time.process_time()
        rep = cross_view_psnr(model, mined, per_bin=per_bin, inversion=cfg)[0]
        cross_cpu = time.process_time() - t0
        cross = {"psnr": rep.nerfel, "n": rep.n, "pairs": rep.pairs}
    return {"config": cfg.to_dict(), "rows": keep, "density": dens.to_dict(), "ref_psnr": ref_psnr,
            "cross_view": cross, "cpu_s": cpu, "cpu_cross_s": cross_cpu,
            "per_crop": [{"row": r, "photometric_error": float(x.photometric_error), "n_inside": int(x.n_inside),
                          "loss_final": float(x.loss_final)} for r, x in zip(keep, results)]}


def pooled_cross(cv: dict | None, max_deg: float = 20.0) -> tuple[float | None, dict]:
    """The cross-view PSNR pooled over the pairs within ``max_deg`` (every pixel of every pair
    alike), and each such pair's squared error by ``(ref, dst)``."""
    if cv is None:
        return None, {}
    from nerfels.train.validate import psnr_from_mse

    pairs = [q for q in cv["pairs"] if q["angle_deg"] <= max_deg]
    sq = sum(q["nerfel_mse"] * q["n_masked"] for q in pairs)
    n = sum(q["n_masked"] for q in pairs)
    return (psnr_from_mse(sq / n) if n else None), {(q["ref"], q["dst"]): q["nerfel_mse"] for q in pairs}


def table(name: str, res: dict, n_crops: int) -> str:
    """One model's markdown table; the last column compares every variant's cross-view pairs
    (0-20 degrees) with the first variant's, pair by pair (lower error on k of n)."""
    first = next(iter(res.values()))
    _, base = pooled_cross(first["cross_view"])
    lines = [f"**{name}** ({n_crops} held-out crops, each inverted from itself; cross-view 0–5 / 5–10 / 10–20°, "
             f"pooled 0–20°):", "",
             "| variant | abs(E t − z*) (cm) | E abs(t − z*) (cm) | sd of t (cm) | alpha inside / free | "
             "ref-view PSNR (dB) | cross-view PSNR (dB) | pooled 0–20° (dB) | cross-view pairs better than "
             f"{next(iter(res))} | CPU s / Nerfel |", "|---|---|---|---|---|---|---|---|---|---|"]
    for v, r in res.items():
        d = r["density"]
        cv = r["cross_view"]
        cvs = "–" if cv is None else " / ".join("–" if x is None else f"{x:.2f}" for x in cv["psnr"][:3])
        pooled, per = pooled_cross(cv)
        common = [k for k in per if k in base]
        better = sum(per[k] < base[k] for k in common)
        against = "–" if r is first else f"{better} of {len(common)}"
        lines.append(f"| {v} | {100 * d['depth_error_median']:.2f} | {100 * d['w1_median']:.2f} | "
                     f"{100 * d['sd_median']:.2f} | {d['alpha_inside_mean']:.3f} / {d['alpha_free_mean']:.3f} | "
                     f"{r['ref_psnr']:.2f} | {cvs} | {'–' if pooled is None else f'{pooled:.2f}'} | "
                     f"{against} | {r['cpu_s'] / max(len(r['rows']), 1):.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mined")
    p.add_argument("models", nargs="+", metavar="NAME=MODEL.pt")
    p.add_argument("--variant", action="append", required=True, metavar="V=PRESET[:field=value,...]")
    p.add_argument("--inverted", type=int, default=64, metavar="K")
    p.add_argument("--cross-view", type=int, default=12, metavar="K", help="pairs per baseline bin (0: skip)")
    p.add_argument("--out", default=None)
    p.add_argument("--report", action="store_true", help="only print the tables of what --out already holds")
    args = p.parse_args(argv)

    import torch

    from nerfels.mining import MinedSet
    from nerfels.train import load_model
    from nerfels.train.validate import validation_rows

    torch.set_num_threads(1)
    mined = MinedSet.load(args.mined)
    rows = validation_rows(mined, args.inverted, seed=1)
    variants = [parse_variant(v) for v in args.variant]
    out: dict = {}
    if args.out and Path(args.out).exists():  # resume: keep what an earlier run measured
        out = json.loads(Path(args.out).read_text())
    if args.report:
        for spec in args.models:
            name = spec.partition("=")[0]
            have = {v: out[name][v] for v, _ in variants if v in out.get(name, {})}
            print(table(name, have, len(rows)) + "\n")
        return 0
    for spec in args.models:
        name, _, path = spec.partition("=")
        model = load_model(path)
        res = out.setdefault(name, {})
        for v, cfg in variants:
            cfg = cfg.replace(crop_size=mined.crop_size)
            if v in res and res[v]["config"] == json.loads(json.dumps(cfg.to_dict())):
                continue
            res[v] = measure(model, mined, rows, cfg, args.cross_view)
            d = res[v]["density"]
            print(f"{name} {v}: |Et-z*| {100 * d['depth_error_median']:.2f} cm, ref {res[v]['ref_psnr']:.2f} dB, "
                  f"cross {res[v]['cross_view'] and res[v]['cross_view']['psnr'][:3]}, {res[v]['cpu_s']:.1f} s",
                  file=sys.stderr, flush=True)
            if args.out:
                Path(args.out).write_text(json.dumps(out, indent=1))
        print(table(name, {v: res[v] for v, _ in variants}, len(rows)) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

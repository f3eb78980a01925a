"""The render figures of a Nerfel model on fixed crops, whatever the machine's load (docs/results.md §3.77):
`nerfels train`'s end-of-run reports are cut to a wall-time budget, so two models' reports under another
load score different crops.  Here every model is scored on the same ones:

    python scripts/pose18_render.py MINED.npz MODEL.pt... [--val-crops 512] [--cross-view 12] [--json OUT.json]

per model: the held-out masked PSNR (`validate` on `validation_rows(mined, K, seed=0)`, train's final
rows), with the frame corrections a model holds the same at the corrected poses, the train PSNR on as
many training crops (train's `_train_psnr`), their gap, and the cross-view PSNR per baseline bin
(`cross_view_psnr`, K pairs per bin)."""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np


def score(mined, path: str, val_crops: int, cross_view: int) -> dict:
    from nerfels.cli.train import _train_psnr
    from nerfels.eval.crossview import cross_view_psnr
    from nerfels.train import load_model, validate, validation_rows
    from nerfels.train.frame_poses import correct_poses, read_frame_poses

    model = load_model(path)
    cfg = model.config
    rows = validation_rows(mined, val_crops, seed=0)
    rep = validate(model.decoder, model.latents, mined, cfg.render, background=cfg.background, rows=rows)
    out = {"model": path, "n_val": rep.nerfel.n_crops, "val_psnr": rep.val_psnr, "train_psnr": _train_psnr(model, mined, rows, cfg)}
    out["gap"] = out["train_psnr"] - out["val_psnr"]
    fc = read_frame_poses(path)
    if fc is not None:
        if tuple(fc.frame_names) != tuple(mined.frame_names):
            raise SystemExit(f"{path}: its corrections are of other frames than the mined set's")
        T = correct_poses(mined.T_nerfel_cam, mined.frame_index, fc.twist).astype(np.asarray(mined.T_nerfel_cam).dtype)
        rc = validate(model.decoder, model.latents, dataclasses.replace(mined, T_nerfel_cam=T), cfg.render,
                      background=cfg.background, rows=rows)
        out["val_psnr_corrected"] = rc.val_psnr
    if cross_view > 0:
        cv, _ = cross_view_psnr(model, mined, per_bin=cross_view, progress=False)
        d = cv.to_dict()
        out["cross_view"] = {"bins": d["bins"], "n": d["n"], "nerfel": d["nerfel"], "planar": d["planar"]}
    return out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mined")
    ap.add_argument("models", nargs="+")
    ap.add_argument("--val-crops", type=int, default=512)
    ap.add_argument("--cross-view", type=int, default=12)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    from nerfels.mining import MinedSet

    mined = MinedSet.load(a.mined)
    res = []
    for p in a.models:
        r = score(mined, p, a.val_crops, a.cross_view)
        res.append(r)
        cv = r.get("cross_view", {})
        print(f"{p}: val {r['val_psnr']:.3f} dB ({r['n_val']} crops), train {r['train_psnr']:.3f}, gap {r['gap']:.3f}"
              + (f", val at the corrected poses {r['val_psnr_corrected']:.3f}" if "val_psnr_corrected" in r else "")
              + (f"; cross-view {cv['bins']} n {cv['n']} " + " / ".join("-" if x is None else f"{x:.2f}" for x in cv["nerfel"])
                 if cv else ""), flush=True)
    if a.json:
        from nerfels.jsonio import write_json

        write_json(a.json, res, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

#!/usr/bin/env python
"""Baked vs MLP renderer of the ``nerfels`` method on a few real pairs (docs/results.md §3).

For each pair the ``nerfels`` method runs twice, ``renderer=baked`` (default) and
``renderer=mlp`` (the reference), with everything else equal.  Inversion is
deterministic (per-Nerfel seeds, one torch thread), so both runs refine the same
recovered Nerfels (checked: the codes the refine stage reports must agree).  An
observer keeps the refine stage's first and last ``StepState`` with the rendered
patches, giving

- ``psnr_init_db``: PSNR of the baked patches against the MLP patches at the same pose
  (the PnP pose, step 0), over the samples both masks keep, colours in [0, 1]
  (``psnr_init_all_db``: over every sample, masks ignored);
- ``dt_m`` / ``dR_deg``: the difference between the two final ``T_query_ref``, and each
  run's error against the ground truth;
- seconds per stage of both runs.

Usage: python scripts/refine_baked_vs_mlp.py DATASET --model model.pt --pnp-results R.json
       [-n 5] [--features sift] [--iters 200] --out OUT.json
(pairs: the first N whose PnP succeeded in the given ``pnp`` results.json).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


class KeepRefine:
    """Observer keeping the refine stage's first and last states with patches and codes."""

    wants = frozenset({"patches", "codes"})

    def __init__(self):
        self.first = None
        self.last = None

    def on_event(self, event) -> None:
        if type(event).__name__ != "StepState" or event.stage != "refine":
            return
        if self.first is None:
            self.first = event
        self.last = event


def psnr(a: np.ndarray, b: np.ndarray) -> float:  # [..., 3] colours in [0, 1]
    mse = float(np.mean((a - b) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(1.0 / mse)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset")
    p.add_argument("--model", required=True)
    p.add_argument("--pnp-results", required=True)
    p.add_argument("-n", type=int, default=5)
    p.add_argument("--features", default="sift")
    p.add_argument("--iters", type=int, default=200, help="joint iterations (default 200, the paper's)")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from nerfels.data import open_sequence
    from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose
    from nerfels.methods import MethodContext, get_method

    pnp = json.loads(Path(args.pnp_results).read_text())
    pairs = [(r["ref"], r["query"]) for r in pnp["pairs"] if r["status"] == "ok"][: args.n]
    seq = open_sequence(args.dataset)
    methods = {r: get_method("nerfels", MethodContext(features=args.features, model_path=Path(args.model),
                                                      options={"renderer": r, "iters": args.iters}))
               for r in ("baked", "mlp")}
    rows = []
    for ref_name, query_name in pairs:
        ref, query = seq[ref_name], seq[query_name]
        T_gt = relative_pose(ref.T_world_cam, query.T_world_cam)
        out = {"ref": ref_name, "query": query_name}
        kept = {}
        for r, method in methods.items():
            obs = KeepRefine()
            res = method.estimate(ref, query, observers=[obs])
            kept[r] = (res, obs)
            t, R = pose_errors_np(res.T_query_ref, T_gt)
            t0, R0 = pose_errors_np(res.T_query_ref_init, T_gt)
            out[r] = {"t_err_m": float(t), "r_err_deg": float(R), "t_err_init_m": float(t0),
                      "r_err_init_deg": float(R0), "seconds": res.seconds}
            print(f"{ref_name} {query_name} {r}: {t0:.4f} m {R0:.3f} deg -> {t:.4f} m {R:.3f} deg, "
                  f"refine {res.seconds.get('refine', 0):.1f} s", file=sys.stderr)
        (rb, ob), (rm, om) = kept["baked"], kept["mlp"]
        pb, pm = ob.first.patches, om.first.patches
        both = pb.mask & pm.mask
        out["codes_max_abs_diff"] = float(np.max(np.abs(ob.first.codes - om.first.codes)))
        out["n_mask_baked"], out["n_mask_mlp"], out["n_mask_both"] = int(pb.mask.sum()), int(pm.mask.sum()), int(both.sum())
        out["psnr_init_db"] = psnr(pb.rendered[both], pm.rendered[both]) if both.any() else None
        out["psnr_init_all_db"] = psnr(pb.rendered, pm.rendered)  # every sample, masks ignored
        dt, dR = pose_errors_np(rb.T_query_ref, rm.T_query_ref)
        out["dt_m"], out["dR_deg"] = float(dt), float(dR)
        rows.append(out)
        print(f"  baked vs mlp: PSNR {out['psnr_init_db']:.2f} dB (masked), pose diff {dt:.5f} m {dR:.4f} deg",
              file=sys.stderr)
    summary = {
        "dataset": str(Path(args.dataset).resolve()), "model": str(Path(args.model).resolve()),
        "pairs": rows,
        "median_psnr_init_db": float(np.median([r["psnr_init_db"] for r in rows if r["psnr_init_db"] is not None])),
        "median_dt_m": float(np.median([r["dt_m"] for r in rows])),
        "median_dR_deg": float(np.median([r["dR_deg"] for r in rows])),
        "median_refine_s": {k: float(np.median([r[k]["seconds"]["refine"] for r in rows])) for k in ("baked", "mlp")},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(summary, indent=1))
    print(json.dumps({k: v for k, v in summary.items() if k != "pairs"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

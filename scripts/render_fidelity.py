"""How faithfully each inverted Nerfel renders the query at the true pose (docs/results.md §3.34).

Per pair of a pairs file: the ``nerfels`` method is run from the truth (``--start gt``,
``preset=noise``, photometric only, one LM step: only its patches are wanted), its
``NerfelPatches`` are rendered at the true pose, and the splat of the reference's own
RGB-D (``simulated``'s ``SplatPatches``, radius = the model's) is rendered on the *same*
centres (the Nerfels' origins) and the *same* query pixels.  Each is compared with the
query sampled at those pixels (``nerfels.solve.fidelity.patch_fidelity``) over the pixels
both masks keep, the query optionally through a Gaussian prefilter of ``--prefilter``
times each patch's grid spacing (``prefiltered_samples``).  One JSON line per pair and
prefilter; ``--report`` prints the medians over all patches.

    python scripts/render_fidelity.py ../shared/data/hololens-000 /work/runs9/pairs/holo-22.csv OUT.jsonl \
      --model assets/models/hololens-000/model.pt --max-pairs 8 --features sift \
      --match-cache /work/cache/hololens-000-sift --inversion-cache /work/cache/inv-hololens \
      --prefilter 0,0.25,0.5,1 [--option patch_size=32 ...] [--label NAME] [--shift [--fd-step 0.005,0.2]] \
      [--pe-alpha 6 --option renderer=mlp]
    python scripts/render_fidelity.py --report OUT.jsonl [MORE.jsonl ...]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
import sys
import time
from pathlib import Path


def captured_parser(doc: str) -> argparse.ArgumentParser:
    """The arguments of the scripts built on ``captured_nerfels`` (``secant_costs``,
    ``bake_rays``, ``bake_profile``): ``DATASET PAIRS OUT`` or ``--report FILE...``, ``--model``,
    ``--features``, ``--match-cache``, ``--inversion-cache`` and ``--option KEY=VALUE``."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("pairs", nargs="?")
    ap.add_argument("out", nargs="?")
    ap.add_argument("--report", nargs="+")
    ap.add_argument("--model", default="assets/demo/model.pt")
    ap.add_argument("--features", default="sift")
    ap.add_argument("--match-cache")
    ap.add_argument("--inversion-cache")
    ap.add_argument("--option", action="append", default=[])
    return ap


def read_pairs(path) -> list[tuple[str, str]]:
    """``[(ref, query)]`` of a pairs CSV (``nerfels pairs``), in its order."""
    with open(path) as f:
        return [(r["ref"], r["query"]) for r in csv.DictReader(f)]


def captured_nerfels(a, pair):
    """``(result, capture, cpu s)``: the ``nerfels`` method on ``pair`` from the truth with one
    LM step, photometric only (``a.option`` on top), its refinement captured
    (``RefinementCapture``: the patch model and the objective), through the memos of
    ``a.match_cache`` / ``a.inversion_cache`` when given (also ``scripts/secant_costs.py``'s)."""
    import dataclasses

    from nerfels.methods import MethodContext
    from nerfels.methods.stages import RefinementCapture
    from nerfels.pipeline import MethodSpec, prepare_pair

    opts = {"preset": "noise", "reprojection": "false", "iters": "1"}
    for o in a.option:
        k, v = o.split("=", 1)
        opts[k] = v
    context = MethodContext(features=a.features, keypoint_noise_px=getattr(a, "keypoint_noise", 0.0),
                            model_path=Path(a.model), seed=0, options=opts, start="gt")
    capture = RefinementCapture()
    pnp_memo = inv = None
    if a.match_cache:
        from nerfels.methods.memo import PnPMemo

        pnp_memo = PnPMemo(root=a.match_cache)
    if a.inversion_cache:
        from nerfels.eval.inversion_cache import InversionCache
        from nerfels.methods.memo import InversionMemo

        inv = InversionMemo(store=InversionCache(a.inversion_cache))
    context = dataclasses.replace(context, refinement_capture=capture, pnp_memo=pnp_memo, inversion_memo=inv)
    t0 = time.process_time()
    result = prepare_pair(pair, MethodSpec("nerfels", context)).estimate()
    return result, capture, time.process_time() - t0


def _pair(a, ref: str, query: str, model) -> list[dict]:
    import numpy as np
    import torch

    from nerfels.geometry.camera import PinholeCamera
    from nerfels.geometry.numpy_ops import nearest_rigid
    from nerfels.pipeline import open_pair
    from nerfels.solve.fidelity import grid_spacing, patch_fidelity, prefilter_sigmas, prefiltered_samples
    from nerfels.solve.patches import image_tensor
    from nerfels.solve.splat import SplatConfig, SplatPatches

    pair = open_pair(a.dataset, ref, query)
    result, capture, cpu = captured_nerfels(a, pair)
    if capture.patch_model is None:
        return [{"ref": ref, "query": query, "error": f"no patches ({result.status}: {result.reason})"}]
    pm = capture.patch_model
    if a.pe_alpha is not None:  # the MLP's point encoding windowed (docs/results.md §3.45)
        pm = pm.windowed(a.pe_alpha)
    T = torch.from_numpy(nearest_rigid(pair.T_query_ref_gt))
    cq = PinholeCamera.from_K(pair.query.K, pair.query.width, pair.query.height)
    cr = PinholeCamera.from_K(pair.ref.K, pair.ref.width, pair.ref.height)
    with torch.no_grad():
        pn = pm.predict(T)
        sp = SplatPatches(image_tensor(pair.ref.rgb), pair.ref.depth, pm.T_ref_nerfel[:, :3, 3].numpy(), cr, cq,
                          SplatConfig(radius=float(model.radius), patch_size=pm.size))
        sp.uv, sp.inside = pm.uv.clone(), pm.inside.clone()
        ps = sp.predict(T)
    image = image_tensor(capture.query.rgb)
    if a.shift and a.fd_step:
        J = secant_jacobian(pm, T, *a.fd_step)  # [P, S, 3, 6], the slope over a finite step
    elif a.shift:
        _, J = pm.predict_with_jacobian(T)  # [P, S, 3, 6], left twist (omega, v)
    common = pn.mask & ps.mask & pm.inside
    spacing = grid_spacing(pm.uv, pm.patch_shape)
    out = []
    for f in a.prefilter:
        sig = prefilter_sigmas(pm.uv, pm.patch_shape, f)
        obs, inside = prefiltered_samples(image, pm.uv, sig)
        m = common & inside
        fn = patch_fidelity(pn.colour, obs, m, pm.patch_shape)
        fs = patch_fidelity(ps.colour, obs, m, pm.patch_shape)
        extra = {}
        if a.shift:
            extra = first_order_shift(J, pn.colour - obs, pn.mask & pm.inside & inside, T)
        out.append({"ref": ref, "query": query, "label": a.label, "options": a.option, "prefilter": f, **extra,
                    "sigma_px": sig.tolist(), "spacing_px": spacing.tolist(), "cpu_s": cpu,
                    "mask_nerfels": (pn.mask & pm.inside).sum(1).tolist(), "mask_simulated": (ps.mask & pm.inside).sum(1).tolist(),
                    "grid": list(pm.patch_shape),
                    "nerfels": fn.to_dict(), "simulated": fs.to_dict()})
    return out


def secant_jacobian(pm, T, step_m: float, step_deg: float):
    """``[P, S, 3, 6]``: the colours' central differences in the left twist over a finite
    step (``step_deg`` for the rotation axes, ``step_m`` for the translation axes): the
    slope a solver sees over that distance, beside the exact derivative at the point
    (docs/results.md §3.42: a rough cost's derivative is not its slope)."""
    import math

    import torch

    from nerfels.geometry.se3 import se3_exp

    cols = []
    for i in range(6):
        h = math.radians(step_deg) if i < 3 else step_m
        e = torch.zeros(6, dtype=torch.float64)
        e[i] = h
        with torch.no_grad():
            up = pm.predict(se3_exp(e) @ T).colour
            dn = pm.predict(se3_exp(-e) @ T).colour
        cols.append((up - dn) / (2 * h))
    return torch.stack(cols, -1)


def first_order_shift(J, r, mask, T) -> dict:
    """The photometric term's first-order shift at ``T`` (photometric only, one common
    noise scale, no brightness: ``-H^+ g`` with ``H = sum J^T J``, ``g = sum J^T r`` over
    the Nerfels' own mask) as rotation (deg) / translation (cm), and per patch the share of
    its residual's norm inside the span of its own Jacobian's six columns."""
    import numpy as np
    import torch

    from nerfels.geometry.numpy_ops import pose_errors_np
    from nerfels.geometry.se3 import se3_exp

    Jm = torch.where(mask[..., None, None], J.to(torch.float64), torch.zeros((), dtype=torch.float64))
    rm = torch.where(mask[..., None], r.to(torch.float64), torch.zeros((), dtype=torch.float64))
    Jp = Jm.reshape(J.shape[0], -1, 6)  # [P, S*3, 6]
    rp = rm.reshape(J.shape[0], -1)  # [P, S*3]
    H = torch.einsum("psi,psj->pij", Jp, Jp)
    g = torch.einsum("psi,ps->pi", Jp, rp)
    xi = -torch.linalg.pinv(H.sum(0)) @ g.sum(0)
    t_err, r_err = pose_errors_np((se3_exp(xi) @ T).numpy(), T.numpy())
    frac = []
    for p in range(J.shape[0]):
        nr = float(rp[p].norm())
        proj = Jp[p] @ (torch.linalg.pinv(H[p]) @ g[p])
        frac.append(float(proj.norm()) / nr if nr > 0 else None)
    return {"shift_r_deg": float(r_err), "shift_t_cm": 100 * float(t_err), "proj_frac": frac,
            "jac_rms": float(Jp.pow(2).sum().div(max(int(mask.sum()) * 3, 1)).sqrt())}


def run(a) -> int:
    from nerfels.numerics import set_threads
    from nerfels.train import load_model

    set_threads(1, "--threads")
    model = load_model(a.model)
    with open(a.pairs) as f:
        pairs = [(r["ref"], r["query"]) for r in csv.DictReader(f)][: a.max_pairs]
    out = Path(a.out)
    for ref, query in pairs:
        try:
            recs = _pair(a, ref, query, model)
        except Exception as e:  # a pair the method cannot solve is reported, not fatal
            recs = [{"ref": ref, "query": query, "label": a.label, "error": f"{type(e).__name__}: {e}"}]
        with open(out, "a") as f:
            for r in recs:
                f.write(json.dumps(r) + "\n")
        print(f"{ref}->{query}: " + (recs[0].get("error") or " ".join(
            f"pf{r['prefilter']}: N {_med(r['nerfels']['psnr']):.2f} dB / S {_med(r['simulated']['psnr']):.2f} dB"
            for r in recs)), flush=True)
    return 0


def _med(v) -> float:
    v = [x for x in v if x is not None and not math.isnan(x)]
    return statistics.median(v) if v else math.nan


def report(files: list[str]) -> int:
    rows: dict[tuple, dict] = {}
    for fn in files:
        for line in Path(fn).read_text().splitlines():
            r = json.loads(line)
            if "error" in r:
                continue
            key = (Path(fn).stem, r.get("label") or "", r["prefilter"])
            d = rows.setdefault(key, {"pairs": set(), "sp": [], "N": {}, "S": {}})
            d["pairs"].add((r["ref"], r["query"]))
            d["sp"] += r["spacing_px"]
            if "shift_r_deg" in r:
                d.setdefault("shift", []).append((r["shift_r_deg"], r["shift_t_cm"]))
                d.setdefault("proj", []).extend(x for x in r["proj_frac"] if x is not None)
                d.setdefault("jac", []).append(r["jac_rms"])
            for side, src in (("N", "nerfels"), ("S", "simulated")):
                for k in ("psnr", "ncc", "grad_corr"):
                    d[side].setdefault(k, []).extend(x for x in r[src][k] if x is not None)
    print("| run | prefilter (x spacing) | pairs | patches | grid spacing (px) | Nerfel PSNR / NCC / grad corr "
          "| splat PSNR / NCC / grad corr |")
    print("|---|---|---|---|---|---|---|")
    for (stem, label, f), d in rows.items():
        n, s = d["N"], d["S"]
        print(f"| {label or stem} | {f:g} | {len(d['pairs'])} | {len(n['psnr'])} | {_med(d['sp']):.1f} | "
              f"{_med(n['psnr']):.2f} / {_med(n['ncc']):.3f} / {_med(n['grad_corr']):.3f} | "
              f"{_med(s['psnr']):.2f} / {_med(s['ncc']):.3f} / {_med(s['grad_corr']):.3f} |" + (
                  "" if "shift" not in d else
                  f" shift {_med([x[0] for x in d['shift']]):.3f} deg / {_med([x[1] for x in d['shift']]):.2f} cm,"
                  f" residual in the Jacobian's span {_med(d['proj']):.3f}, Jacobian rms {_med(d['jac']):.3f}"))
    return 0


def main(argv=None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv and argv[0] == "--report":
        return report(argv[1:])
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset")
    p.add_argument("pairs")
    p.add_argument("out")
    p.add_argument("--model", required=True)
    p.add_argument("--max-pairs", type=int, default=8)
    p.add_argument("--features", default="sift")
    p.add_argument("--keypoint-noise", type=float, default=0.0)
    p.add_argument("--match-cache")
    p.add_argument("--inversion-cache")
    p.add_argument("--option", action="append", default=[])
    p.add_argument("--prefilter", type=lambda s: [float(x) for x in s.split(",")], default=[0.0])
    p.add_argument("--label", default="")
    p.add_argument("--shift", action="store_true", help="also the first-order shift at the truth (the Jacobian)")
    p.add_argument("--pe-alpha", type=float, default=None,
                   help="render the Nerfels with the MLP's point encoding windowed at this alpha (BARF, §3.45)")
    p.add_argument("--fd-step", type=lambda s: tuple(float(x) for x in s.split(",")), default=None,
                   help="M,DEG: the shift's Jacobian from central differences over this step (metres, degrees) "
                        "instead of the exact derivative")
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

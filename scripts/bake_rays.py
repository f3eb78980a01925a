"""Where the bake departs from the MLP, ray by ray, at the true pose (docs/results.md §3.51).

Per pair of a pairs file: the ``nerfels`` method's patches are built from the truth (one LM
step, photometric only: ``render_fidelity.captured_nerfels``), and every patch ray is rendered
at the true pose by several fields on the *same* samples (``NerfelPatches`` with the same
pixels, the same ``RenderConfig``): the bake as the method builds it, the MLP, and the hybrids
(``density=`` / ``colour=``), and a bake with ``--bake NAME=FIELD=VALUE`` (a ``BakeConfig`` field
changed, e.g. ``raw=density=raw``).  Against the MLP (``renderer=mlp``, the reference), per ray:
the composited colour (over the model's background), the opacity (accumulated alpha), the
expected termination depth (``t / alpha``: the z of the ray's visible surface, the rays have
``d_z = 1``) and the weights' spread.  Rays are split into the core (the MLP's alpha > 0.95)
and the edge (0.05 < alpha <= 0.95).  With ``--shift H`` each field's photometric first-order
shift ``-H^+ g`` at the truth over a central difference of step ``H`` (m / rad: the slope over
``H``, ``render_fidelity.first_order_shift``) is added.  One JSON line per pair; ``--report``
prints the medians.

    python scripts/bake_rays.py /work/runs9/demo-room /work/runs9/pairs/synth-20.csv OUT.jsonl \
      --model assets/demo/model.pt --features sift --match-cache /work/cache/demo-room-sift \
      --inversion-cache runs/bu/inv --max-pairs 5 [--bake raw=density=raw] [--shift 0.001]
    python scripts/bake_rays.py --report OUT.jsonl
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _fields(pm, bakes: dict):
    """``{name: NerfelPatches}`` on ``pm``'s pixels: the method's bake, the MLP, the hybrids, and
    each ``--bake`` variant (its own grid from ``bake_nerfels``)."""
    import dataclasses

    from nerfels.solve.nerfel_patches import NerfelPatches, bake_nerfels

    def like(baked, density, colour):
        m = NerfelPatches(pm.decoder, pm._codes, pm.T_ref_nerfel, _T0[0], pm.camera, pm.render, baked=baked,
                          patch_size=pm.size, background=pm.background, density=density, colour=colour)
        m.uv, m.inside, m.rays_d, m.rays_o = pm.uv, pm.inside, pm.rays_d, pm.rays_o
        return m

    out = {"bake": pm, "mlp": like(None, "mlp", "mlp"), "bc": like(pm.baked, "mlp", "baked"),
           "bd": like(pm.baked, "baked", "mlp")}
    for name, (field, value) in bakes.items():
        cfg0 = _BAKE_CONFIG[0]
        kind = type(getattr(cfg0, field))
        cfg = dataclasses.replace(cfg0, **{field: kind(value) if kind is not bool else value == "true"})
        grid = bake_nerfels(pm.decoder, pm._codes, pm.T_ref_nerfel, cfg)
        out[name] = like(grid, "baked", "baked")
        out[name + "-bd"] = like(grid, "baked", "mlp")  # its density under the MLP's colour
    return out


_T0: list = [None]
_BAKE_CONFIG: list = [None]


def _stats(out, ref, bg: float) -> dict:
    """Per-ray differences of ``out`` (a ``RenderOutput``) from ``ref`` (the MLP's)."""
    import torch

    a, a0 = out.alpha.double(), ref.alpha.double()
    t, t0 = out.expected_t().double(), ref.expected_t().double()
    c = out.rgb.double() + (1 - a[..., None]) * bg
    c0 = ref.rgb.double() + (1 - a0[..., None]) * bg
    core, edge = a0 > 0.95, (a0 > 0.05) & (a0 <= 0.95)
    both = core & (a > 0.95)
    dz = (t - t0)[both] * 1000  # mm (d_z = 1: t is the depth)
    med = lambda v: float(v.median()) if v.numel() else float("nan")  # noqa: E731
    mean = lambda v: float(v.mean()) if v.numel() else float("nan")  # noqa: E731
    dc = (c - c0).norm(dim=-1)
    return {"n_core": int(core.sum()), "n_edge": int(edge.sum()),
            "dz_med_mm": med(dz), "dz_mean_mm": mean(dz), "dz_absmed_mm": med(dz.abs()),
            "da_core": mean((a - a0)[core]), "da_edge": mean((a - a0)[edge]),
            "da_all": mean((a - a0)[a0 > 0.05]),
            "mask_gain": int(((a > 0.5) & ~(a0 > 0.5)).sum()), "mask_loss": int((~(a > 0.5) & (a0 > 0.5)).sum()),
            "dc_rms_core": float(dc[core].pow(2).mean().sqrt()) if core.any() else float("nan"),
            "dc_rms_edge": float(dc[edge].pow(2).mean().sqrt()) if edge.any() else float("nan")}


def _pair(a, ref: str, query: str) -> dict:
    import torch

    from nerfels.geometry.numpy_ops import nearest_rigid
    from nerfels.pipeline import open_pair
    from nerfels.solve.patches import image_tensor
    from render_fidelity import captured_nerfels, first_order_shift, secant_jacobian

    pair = open_pair(a.dataset, ref, query)
    result, capture, _ = captured_nerfels(a, pair)
    if capture.patch_model is None:
        return {"ref": ref, "query": query, "error": f"no patches ({result.status}: {result.reason})"}
    pm = capture.patch_model
    T = torch.from_numpy(nearest_rigid(pair.T_query_ref_gt))
    _T0[0] = T.numpy()
    from nerfels.render.baked import BakeConfig

    _BAKE_CONFIG[0] = BakeConfig(resolution=pm.baked.resolution, radius=float(pm.render.radius))
    fields = _fields(pm, a.bake)
    with torch.no_grad():
        outs = {n: f.render_output(T) for n, f in fields.items()}
    row = {"ref": ref, "query": query, "n_samples": int(pm.render.n_coarse), "resolution": pm.baked.resolution,
           "fields": {n: _stats(o, outs["mlp"], pm.background) for n, o in outs.items() if n != "mlp"}}
    if pair.query.depth is not None:  # each field's depth against the query's own depth map (exact on the room)
        import numpy as np

        D = np.asarray(pair.query.depth, np.float64)
        uv = pm.uv.reshape(-1, 2).round().long().numpy()
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < D.shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < D.shape[0])
        z = np.full(len(uv), np.nan)
        z[ok] = D[uv[ok, 1], uv[ok, 0]]
        z = torch.from_numpy(z)  # [P * S], as the render's rays
        row["vs_depth"] = {}
        # the same Nerfels in the reference camera, on the pixels their spheres cover there
        # (where they were inverted), against the reference's own depth map
        from nerfels.geometry.camera import PinholeCamera
        from nerfels.solve.nerfel_patches import NerfelPatches

        cam_r = PinholeCamera.from_K(pair.ref.K, pair.ref.width, pair.ref.height)
        I4 = torch.eye(4, dtype=torch.float64)
        Dr = np.asarray(pair.ref.depth, np.float64)
        for n, dens, col in (("ref:mlp", "mlp", "mlp"), ("ref:bake", "baked", "baked")):
            m = NerfelPatches(pm.decoder, pm._codes, pm.T_ref_nerfel, I4.numpy(), cam_r, pm.render, baked=pm.baked,
                              patch_size=pm.size, background=pm.background, density=dens, colour=col)
            with torch.no_grad():
                o = m.render_output(I4)
            uvr = m.uv.reshape(-1, 2).round().long().numpy()
            okr = (uvr[:, 0] >= 0) & (uvr[:, 0] < Dr.shape[1]) & (uvr[:, 1] >= 0) & (uvr[:, 1] < Dr.shape[0])
            zr = np.full(len(uvr), np.nan)
            zr[okr] = Dr[uvr[okr, 1], uvr[okr, 0]]
            zr = torch.from_numpy(zr)
            sel = (o.alpha > 0.95) & torch.isfinite(zr) & (zr > 0)
            d = (o.expected_t().double() - zr)[sel] * 1000
            row["vs_depth"][n] = {"n": int(sel.sum()), "med_mm": float(d.median()), "absmed_mm": float(d.abs().median()),
                                  "within_5mm": float((d.abs() < 5).double().mean())}
        for n, o in outs.items():
            sel = (o.alpha > 0.95) & torch.isfinite(z) & (z > 0)
            d = (o.expected_t().double() - z)[sel] * 1000
            row["vs_depth"][n] = {"n": int(sel.sum()), "med_mm": float(d.median()), "absmed_mm": float(d.abs().median()),
                                  "within_5mm": float((d.abs() < 5).double().mean())}
    if a.shift:
        image = image_tensor(capture.query.rgb)
        from nerfels.solve.fidelity import prefiltered_samples, prefilter_sigmas

        obs, inside = prefiltered_samples(image, pm.uv, prefilter_sigmas(pm.uv, pm.patch_shape, 0.0))
        for h in a.shift:
            row[f"shift_{h:g}"] = {}
            for n, f in fields.items():
                with torch.no_grad():
                    pn = f.predict(T)
                J = secant_jacobian(f, T, h, math.degrees(h))
                s = first_order_shift(J, pn.colour - obs, pn.mask & f.inside & inside, T)
                row[f"shift_{h:g}"][n] = {"r_deg": s["shift_r_deg"], "t_cm": s["shift_t_cm"],
                                          "jac_rms": s["jac_rms"]}
    return row


def report(paths: list[str]) -> None:
    rows = [json.loads(line) for p in paths for line in Path(p).read_text().splitlines() if line.strip()]
    rows = [r for r in rows if "fields" in r]
    names = list(rows[0]["fields"]) if rows else []
    shifts = sorted({k for r in rows for k in r if k.startswith("shift_")}, key=lambda k: float(k[6:]))
    keys = ["dz_med_mm", "dz_absmed_mm", "da_core", "da_edge", "mask_gain", "mask_loss", "dc_rms_core", "dc_rms_edge"]
    print(f"{len(rows)} pairs; each field against the MLP on the same samples, per ray at the truth; medians over "
          "the pairs of each pair's figure (dz: bake depth - MLP depth on rays both see opaque, mm; da: opacity "
          "difference, mean over the core / edge rays; mask gain / loss: rays over / under alpha 0.5 that the MLP "
          "has under / over; dc: colour difference RMS)")
    print("| field | " + " | ".join(keys) + "".join(f" | shift over {float(k[6:]) * 1000:g} mm: R deg / t cm (Jacobian RMS)"
                                                   for k in shifts) + " |")
    print("|---|" + "---|" * (len(keys) + len(shifts)))
    med = lambda v: statistics.median(v) if v else float("nan")  # noqa: E731
    for n in names + (["mlp"] if shifts else []):
        cells = []
        for k in keys:
            v = [r["fields"][n][k] for r in rows if n in r["fields"] and not math.isnan(r["fields"][n][k])]
            cells.append(f"{med(v):.3g}" if n != "mlp" else "–")
        for k in shifts:
            s = [r[k][n] for r in rows if n in r.get(k, {})]
            cells.append(f"{med([x['r_deg'] for x in s]):.3f} / {med([x['t_cm'] for x in s]):.2f} "
                         f"({med([x['jac_rms'] for x in s]):.1f})")
        print(f"| {n} | " + " | ".join(cells) + " |")
    if any("vs_depth" in r for r in rows):
        print("each field's termination depth minus the query's depth map, rays with alpha > 0.95 (medians over the "
              "pairs): signed median mm, median |.| mm, share within 5 mm")
        for n in names + ["mlp", "ref:mlp", "ref:bake"]:
            v = [r["vs_depth"][n] for r in rows if n in r.get("vs_depth", {})]
            if not v:
                continue
            print(f"| {n} | {med([x['med_mm'] for x in v]):.2f} | {med([x['absmed_mm'] for x in v]):.2f} | "
                  f"{med([x['within_5mm'] for x in v]):.2f} |")


def main() -> None:
    from render_fidelity import captured_parser, read_pairs

    ap = captured_parser(__doc__)
    ap.add_argument("--max-pairs", type=int, default=0)
    ap.add_argument("--bake", action="append", default=[], help="NAME=FIELD=VALUE: a bake with a BakeConfig field set")
    ap.add_argument("--shift", type=lambda v: [float(x) for x in v.split(",")], default=[],
                    help="H1,H2: each field's first-order shift over central differences of step H (m and rad)")
    a = ap.parse_args()
    if a.report:
        return report(a.report)
    if not (a.dataset and a.pairs and a.out):
        ap.error("give DATASET PAIRS OUT, or --report")
    bakes = {}
    for spec in a.bake:
        parts = spec.split("=", 2)
        if len(parts) != 3:
            ap.error(f"--bake wants NAME=FIELD=VALUE, got {spec!r}")
        bakes[parts[0]] = (parts[1], parts[2])
    a.bake = bakes
    pairs = read_pairs(a.pairs)
    if a.max_pairs:
        pairs = pairs[:a.max_pairs]
    with open(a.out, "w") as out:
        for ref, query in pairs:
            row = _pair(a, ref, query)
            out.write(json.dumps(row) + "\n")
            out.flush()
            print(ref, query, json.dumps(row.get("fields", {}).get("bake", row.get("error"))), file=sys.stderr)
    report([a.out])


if __name__ == "__main__":
    main()

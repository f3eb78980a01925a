"""Why the oracle (``simulated``) drifts on exact data (docs/results.md §3.55).

``centres``: the pixel-centre convention on one exact synthetic pair. Every reference pixel
centre with valid depth is back-projected through the exact depth and pose into the query,
and the query is sampled there (``nerfels.solve.patches.sample_bilinear``, the sampler the
photometric term uses) shifted by ``(dx, dy)`` pixels. Pixels the query sees elsewhere
(occluded: the query's own depth at the projection differs by more than 1%) or near a depth
step of either view are left out. If the renderer, the projection and the sampler place
pixel centres alike, the RMS colour residual is smallest at ``(0, 0)``.

``residuals``: ``simulated``'s patches at the true pose. For each pair the method is run
from the truth for one LM step (photometric only; only its patches are wanted, captured by
``RefinementCapture``), its ``SplatPatches`` are rendered at the truth and compared with the
query at the patch pixels. Per patch: the RMS residual over the mask, the share of its
masked pixels whose true surface (from the query's exact depth) is hidden in the reference
or lies outside the Nerfel sphere (what the splat cannot show: an occlusion), the share of
its cloud's reference pixels beside a depth step, and the cloud's depth span.

    python scripts/oraclegap.py centres /work/runs9/demo-room --ref 0 --query 4
    python scripts/oraclegap.py residuals /work/runs9/demo-room PAIRS.csv --max-pairs 4 \
        --match-cache /work/cache/demo-room-sift --out OUT.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def depth_step_mask(depth: np.ndarray, rel: float = 0.05) -> np.ndarray:
    """``[H, W]`` bool: a pixel with a 4-neighbour whose depth differs by more than ``rel``
    of its own, or with no valid depth (0) itself or beside it."""
    d = np.asarray(depth, np.float64)
    m = ~(d > 0)
    for ax in (0, 1):
        a, b = np.take(d, range(0, d.shape[ax] - 1), ax), np.take(d, range(1, d.shape[ax]), ax)
        step = (np.abs(a - b) > rel * np.minimum(a, b)) | ~(a > 0) | ~(b > 0)
        sl_a = [slice(None)] * 2
        sl_b = [slice(None)] * 2
        sl_a[ax], sl_b[ax] = slice(0, -1), slice(1, None)
        m[tuple(sl_a)] |= step
        m[tuple(sl_b)] |= step
    return m


def centre_residuals(ref, query, T_query_ref, offsets, edge_rel=0.05, occ_rel=0.01) -> dict:
    """RMS colour residual (0-255 grey levels, all channels) of reference pixel centres against
    the query sampled at their exact projection + each ``(dx, dy)`` of ``offsets``."""
    import torch

    from nerfels.solve.patches import image_tensor, sample_bilinear

    H, W = ref.depth.shape
    v, u = np.mgrid[0:H, 0:W]
    z = ref.depth.astype(np.float64)
    keep = (z > 0) & ~depth_step_mask(ref.depth, edge_rel)
    Kr, Kq = np.asarray(ref.K, np.float64), np.asarray(query.K, np.float64)
    pix = np.stack([u[keep], v[keep], np.ones(keep.sum())]).astype(np.float64)
    X = (np.linalg.inv(Kr) @ pix) * z[keep]
    Xq = T_query_ref[:3, :3] @ X + T_query_ref[:3, 3:4]
    p = Kq @ Xq
    uq, vq, zq = p[0] / p[2], p[1] / p[2], Xq[2]
    inside = (uq >= 2) & (uq <= W - 3) & (vq >= 2) & (vq <= H - 3) & (zq > 0)
    ui, vi = np.clip(np.round(uq).astype(int), 0, W - 1), np.clip(np.round(vq).astype(int), 0, H - 1)
    dq = query.depth.astype(np.float64)[vi, ui]
    qedge = depth_step_mask(query.depth, edge_rel)[vi, ui]
    ok = inside & (np.abs(dq - zq) < occ_rel * zq) & ~qedge
    colours = ref.rgb.reshape(-1, 3)[np.flatnonzero(keep)][ok].astype(np.float64)
    img = image_tensor(query.rgb)
    uv = torch.from_numpy(np.stack([uq[ok], vq[ok]], 1))
    out = {"n_pixels": int(ok.sum()), "rms": {}}
    for dx, dy in offsets:
        s, _ = sample_bilinear(img, uv + torch.tensor([dx, dy], dtype=torch.float64))
        r = s.numpy() * 255.0 - colours
        out["rms"][f"{dx:+.2f},{dy:+.2f}"] = float(np.sqrt((r ** 2).mean()))
    return out


def cmd_centres(a) -> int:
    from nerfels.pipeline import open_pair

    pair = open_pair(a.dataset, a.ref, a.query)
    T = np.asarray(pair.T_query_ref_gt, np.float64)
    half = [(0.0, 0.0), (0.5, 0.0), (-0.5, 0.0), (0.0, 0.5), (0.0, -0.5), (0.5, 0.5), (-0.5, -0.5)]
    res = centre_residuals(pair.ref, pair.query, T, half)
    fine = [(dx, dy) for dx in np.arange(-0.6, 0.61, 0.1) for dy in np.arange(-0.6, 0.61, 0.1)]
    grid = centre_residuals(pair.ref, pair.query, T, [(round(x, 2) + 0.0, round(y, 2) + 0.0) for x, y in fine])
    best = min(grid["rms"], key=grid["rms"].get)
    print(f"{pair.ref.name} -> {pair.query.name}: {res['n_pixels']} reference pixel centres (visible, off depth steps)")
    for k, r in res["rms"].items():
        print(f"  offset (dx, dy) = ({k}) px: RMS residual {r:.3f} grey levels")
    print(f"  finest 0.1 px grid over +-0.6 px: minimum at ({best}) px, RMS {grid['rms'][best]:.3f}")
    if a.rerender:  # the same two frames rendered here: exact float depth, point-sampled and antialiased
        from nerfels.data.frame import Frame
        from nerfels.data.synth import SynthConfig, antialiased_room_pair, build_room, render_frame, room_trajectory

        cfg = SynthConfig(frames=60, width=pair.ref.width, height=pair.ref.height)
        i, j = int(pair.ref.name.split("-")[-1]), int(pair.query.name.split("-")[-1])
        scene = build_room(cfg)
        poses, _ = room_trajectory(scene, cfg)
        frames = []
        for k in (i, j):
            rgb, depth, _ = render_frame(scene, cfg.K, poses[k], cfg.width, cfg.height)
            frames.append(Frame(f"frame-{k:06d}", rgb, depth, cfg.K.copy(), poses[k]))
        print(f"  re-rendered here: poses equal the files' to {np.abs(poses[i] - pair.ref.T_world_cam).max():.1e}, "
              f"colour identical: {bool((frames[0].rgb == pair.ref.rgb).all() and (frames[1].rgb == pair.query.rgb).all())}")
        aa = antialiased_room_pair(i, j, cfg)
        for label, (fr, fq, Tq) in (("point-sampled, float depth", (frames[0], frames[1], T)),
                                    ("antialiased 2x2, float depth", aa)):
            g = centre_residuals(fr, fq, np.asarray(Tq, np.float64), [(round(x, 2) + 0.0, round(y, 2) + 0.0) for x, y in fine])
            b = min(g["rms"], key=g["rms"].get)
            print(f"  {label}: {g['n_pixels']} pixels, RMS at (0, 0) {g['rms']['+0.00,+0.00']:.3f}, "
                  f"at (+-0.5, 0) {g['rms']['+0.50,+0.00']:.3f} / {g['rms']['-0.50,+0.00']:.3f}, "
                  f"at (0, +-0.5) {g['rms']['+0.00,+0.50']:.3f} / {g['rms']['+0.00,-0.50']:.3f}; minimum at ({b}) px")
    return 0


def cmd_residuals(a) -> int:
    import dataclasses
    import time

    import torch

    from nerfels.atomic import atomic_write
    from nerfels.geometry.numpy_ops import nearest_rigid
    from nerfels.methods import MethodContext
    from nerfels.methods.memo import PnPMemo
    from nerfels.methods.stages import RefinementCapture
    from nerfels.pipeline import MethodSpec, open_pair, prepare_pair
    from nerfels.solve.patches import image_tensor, sample_bilinear
    from render_fidelity import read_pairs

    rows = []
    for ref_name, query_name in read_pairs(a.pairs)[: a.max_pairs]:
        pair = open_pair(a.dataset, ref_name, query_name)
        opts = {"preset": "noise", "reprojection": "false", "iters": "1"}
        for o in a.option:
            k, v = o.split("=", 1)
            opts[k] = v
        cap = RefinementCapture()
        ctx = MethodContext(features="sift", seed=0, options=opts, start="gt", refinement_capture=cap,
                            pnp_memo=PnPMemo(root=a.match_cache) if a.match_cache else None)
        t0 = time.process_time()
        prepare_pair(pair, MethodSpec("simulated", ctx)).estimate()
        pm = cap.patch_model
        T = torch.from_numpy(nearest_rigid(pair.T_query_ref_gt))
        with torch.no_grad():
            pred = pm.predict(T)
            obs, inside = sample_bilinear(image_tensor(pair.query.rgb), pm.uv)
        r = ((pred.colour - obs) * 255.0).numpy()  # [P, S, 3] grey levels
        from nerfels.solve.fidelity import grid_spacing, prefilter_sigmas, prefiltered_samples

        spacing = grid_spacing(pm.uv, pm.patch_shape)
        obs_pf, _ = prefiltered_samples(image_tensor(pair.query.rgb), pm.uv, prefilter_sigmas(pm.uv, pm.patch_shape, 0.5))
        r_pf = ((pred.colour - obs_pf) * 255.0).numpy()  # against the query anti-aliased at 0.5x the spacing
        mask = (pred.mask & inside).numpy()
        # the true surface at each query pixel, from the query's exact depth, in the reference
        uv = pm.uv.numpy()
        H, W = pair.query.depth.shape
        ui, vi = np.clip(uv[..., 0].astype(int), 0, W - 1), np.clip(uv[..., 1].astype(int), 0, H - 1)
        zq = pair.query.depth.astype(np.float64)[vi, ui]
        Kq, Kr = np.asarray(pair.query.K, np.float64), np.asarray(pair.ref.K, np.float64)
        pix = np.stack([uv[..., 0], uv[..., 1], np.ones_like(zq)], -1)
        Xq = (pix @ np.linalg.inv(Kq).T) * zq[..., None]
        Tr = np.linalg.inv(pair.T_query_ref_gt)
        Xr = Xq @ Tr[:3, :3].T + Tr[:3, 3]
        pr = Xr @ Kr.T
        ur, vr = pr[..., 0] / pr[..., 2], pr[..., 1] / pr[..., 2]
        in_ref = (zq > 0) & (Xr[..., 2] > 0) & (ur >= 0) & (ur <= W - 1) & (vr >= 0) & (vr <= H - 1)
        dr = pair.ref.depth.astype(np.float64)[np.clip(np.round(vr).astype(int), 0, H - 1),
                                               np.clip(np.round(ur).astype(int), 0, W - 1)]
        visible = in_ref & (np.abs(dr - Xr[..., 2]) < 0.02 * Xr[..., 2])
        centres = np.asarray(pm.centres, np.float64)  # [P, 3] reference camera
        in_sphere = np.linalg.norm(Xr - centres[:, None], axis=-1) <= pm.settings.radius
        seen = visible & in_sphere  # the splat's cloud holds this pixel's true surface
        step = depth_step_mask(pair.ref.depth)
        c = pm.clouds
        pts, val = c.points.numpy(), c.valid.numpy()
        for p in range(pm.n_patches):
            k = mask[p]
            P3 = pts[p][val[p]]
            q = P3 @ Kr.T
            cu, cv = np.round(q[:, 0] / q[:, 2]).astype(int), np.round(q[:, 1] / q[:, 2]).astype(int)
            zc = P3[:, 2]
            row = {"ref": ref_name, "query": query_name, "patch": p, "n_mask": int(k.sum()),
                   "rms": float(np.sqrt((r[p][k] ** 2).mean())) if k.any() else math.nan,
                   "rms_prefilter05": float(np.sqrt((r_pf[p][k] ** 2).mean())) if k.any() else math.nan,
                   "spacing_px": float(spacing[p]),
                   "rms_seen": float(np.sqrt((r[p][k & seen[p]] ** 2).mean())) if (k & seen[p]).any() else math.nan,
                   "rms_unseen": float(np.sqrt((r[p][k & ~seen[p]] ** 2).mean())) if (k & ~seen[p]).any() else math.nan,
                   "unseen_share": float((k & ~seen[p]).sum() / max(k.sum(), 1)),
                   "edge_share": float(step[np.clip(cv, 0, H - 1), np.clip(cu, 0, W - 1)].mean()),
                   "depth_span": float((zc.max() - zc.min()) / centres[p, 2]),
                   "stride": int(c.stride[p]), "cpu_s": time.process_time() - t0}
            rows.append(row)
        print(f"{ref_name} -> {query_name}: RMS per patch " + " ".join(f"{x['rms']:.1f}" for x in rows[-pm.n_patches:])
              + " | unseen share " + " ".join(f"{x['unseen_share']:.2f}" for x in rows[-pm.n_patches:]), flush=True)
    with atomic_write(a.out) as f:
        f.write(json.dumps(rows, indent=0) + "\n")
    return report(rows)


def _med(v):
    v = [x for x in v if not math.isnan(x)]
    return float(np.median(v)) if v else math.nan


def report(rows) -> int:
    from scipy.stats import spearmanr

    print(f"{len(rows)} patches over {len({(r['ref'], r['query']) for r in rows})} pairs")
    print(f"  median RMS residual at the truth: {_med([r['rms'] for r in rows]):.2f} grey levels; "
          f"on pixels whose surface the cloud holds {_med([r['rms_seen'] for r in rows]):.2f}, "
          f"on the others {_med([r['rms_unseen'] for r in rows]):.2f}")
    print(f"  median share of masked pixels the cloud does not hold: {_med([r['unseen_share'] for r in rows]):.3f}; "
          f"cloud pixels beside a depth step: {_med([r['edge_share'] for r in rows]):.3f}; "
          f"depth span {_med([r['depth_span'] for r in rows]):.3f} of the centre's depth; "
          f"stride {_med([r['stride'] for r in rows]):.0f}")
    ok = [r for r in rows if not math.isnan(r["rms"])]
    print(f"  grid spacing {_med([r.get('spacing_px', math.nan) for r in ok]):.2f} px; RMS against the query "
          f"prefiltered at 0.5x the spacing {_med([r.get('rms_prefilter05', math.nan) for r in ok]):.2f}")
    tot = sum(r["n_mask"] * r["rms"] ** 2 for r in ok)
    un = sum(r["n_mask"] * r["unseen_share"] * r["rms_unseen"] ** 2 for r in ok if not math.isnan(r["rms_unseen"]))
    print(f"  share of the squared residual at the truth on pixels the cloud does not hold: {un / tot:.3f}; "
          f"masked pixels a patch: median {_med([r['n_mask'] for r in ok]):.0f}")
    for key in ("unseen_share", "edge_share", "depth_span"):
        rho, p = spearmanr([r[key] for r in ok], [r["rms"] for r in ok])
        print(f"  Spearman rho(RMS, {key}) = {rho:+.2f} (p {p:.2g})")
    lo = [r["rms"] for r in ok if r["edge_share"] == 0 and r["unseen_share"] < 0.02]
    hi = [r["rms"] for r in ok if not (r["edge_share"] == 0 and r["unseen_share"] < 0.02)]
    print(f"  patches on one surface, fully seen: {len(lo)}, median RMS {_med(lo):.2f}; the others: {len(hi)}, {_med(hi):.2f}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("centres")
    c.add_argument("dataset")
    c.add_argument("--ref", default="0")
    c.add_argument("--query", default="4")
    c.add_argument("--rerender", action="store_true", help="also render the two frames here (float depth, antialiased)")
    r = sub.add_parser("residuals")
    r.add_argument("dataset")
    r.add_argument("pairs")
    r.add_argument("--max-pairs", type=int, default=4)
    r.add_argument("--match-cache")
    r.add_argument("--option", action="append", default=[])
    r.add_argument("--out", required=True)
    rp = sub.add_parser("report")
    rp.add_argument("file")
    a = ap.parse_args(argv)
    if a.cmd == "centres":
        return cmd_centres(a)
    if a.cmd == "residuals":
        return cmd_residuals(a)
    return report(json.loads(Path(a.file).read_text()))


if __name__ == "__main__":
    raise SystemExit(main())

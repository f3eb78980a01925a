"""Why a sequence's Nerfels do not follow its oracle: per patch at the truth (docs/results.md §3.67).

Per pair of a pairs file, at the ground-truth pose, photometric term only (``preset=noise``,
``reprojection=false``, ``n_select=N``), on the *same* keypoints:

- ``nerfels`` (the shipped model, inversions from ``--inversion-cache``) and ``simulated`` (the
  reference's own RGB-D splatted: the oracle) are each built through their method (one LM step from
  the truth, ``RefinementCapture``); the keypoints each selected are compared (cause d: how many of
  them the Nerfels keep);
- the oracle is also splatted on the Nerfels' own centres and query pixels (``S@N``), so the
  Nerfels' residual to the query splits row by row into ``r_N = (N - S@N) + (S@N - q)``: the
  Nerfel's render error against the oracle (the model and its inversion) and the oracle's own
  residual seen through the Nerfels' Jacobian (the data);
- per patch: the residual RMS to the query of ``N`` and ``S@N``, the RMS of ``N - S@N``; the same in
  the *reference* camera (the Nerfel rendered where it was inverted, against the reference image:
  cause b); the gradient ``g_p`` and Gauss-Newton Hessian ``H_p`` of each (``N`` from its own
  Jacobian over its own mask as the solver weighs it -- checked against
  ``nerfels.solve.information.pose_information``; ``S`` from its own problem), and ``g_p``'s two
  parts ``A`` (render error) and ``B`` (data) over the rows both masks keep;
- the Nerfel's centre against the keypoint's lifted point (the inversion's move: a geometry offset).

``--report`` pools the pairs: the term's first-order shift ``-H^+ g`` of each, of ``A`` and of ``B``
(rotation deg / translation cm), and how the per-patch shifts combine (``nerfels.solve.shared_shift``:
the common part against the patch-specific part, split halves pooled over the pairs, §3.32), joined
with converged drifts from ``results.json`` files (``--drift NAME=RUN``).

    python scripts/redk_patches.py ../shared/data/7scenes-redkitchen /work/runs9/pairs/kitchen-20.csv OUT.jsonl \\
      --model assets/models/7scenes-redkitchen/model.pt --match-cache /work/cache/7scenes-redkitchen-sift \\
      --inversion-cache /work/cache/inv-kitchen --n 24 [--max-pairs 10] [--option K=V ...]
    python scripts/redk_patches.py --report OUT.jsonl [--drift N24=RUN_DIR --drift S24=RUN_DIR ...]
    python scripts/redk_patches.py refine DATASET PAIRS OUTDIR --model ... [--variants plain,masked,oracle-on-N]

``refine``: LM to convergence from the truth with the Nerfels as run (``plain``), the Nerfels on the
rows the oracle's coverage keeps (``masked``: part C dropped) and the oracle on the Nerfels' centres
and pixels (``oracle-on-N``), each into ``OUTDIR/<variant>/results.json``.

Tests: tests/test_redk_patches.py (the row split of the shift is exact and linear; the pooled
split-halves share of a planted common offset; the angle between two shifts).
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

import numpy as np


# ----------------------------------------------------------------------------- numerics (tested)

def normal_equations(J: np.ndarray, r: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per patch ``(g [P, 6], H [P, 6, 6])``: ``sum J^T r`` and ``sum J^T J`` over the valid rows
    (``J [P, S, 3, 6]``, ``r [P, S, 3]``, ``valid [P, S]``), unit weights (a block's common weight
    cancels in every shift and share below)."""
    v = np.asarray(valid, bool)[..., None]
    Jm = np.where(v[..., None], J, 0.0).reshape(J.shape[0], -1, 6)
    rm = np.where(v, r, 0.0).reshape(r.shape[0], -1)
    return np.einsum("psi,ps->pi", Jm, rm), np.einsum("psi,psj->pij", Jm, Jm)


def pinv(A: np.ndarray) -> np.ndarray:
    """Pseudo-inverse of a symmetric PSD matrix (eigenvalues under 1e-10 of the largest dropped)."""
    A = 0.5 * (A + A.T)
    w, V = np.linalg.eigh(A)
    keep = w > max(w.max(), 0.0) * 1e-10
    return (V[:, keep] / w[keep]) @ V[:, keep].T


def term_shift(g: np.ndarray, H: np.ndarray) -> np.ndarray:  # [P, 6], [P, 6, 6] -> [6]
    """The term's Gauss-Newton shift ``-(sum H_p)^+ sum g_p``."""
    return -pinv(H.sum(0)) @ g.sum(0)


def shift_size(T: np.ndarray, xi: np.ndarray) -> tuple[float, float]:
    """``(deg, cm)``: first-order rotation and translation change of a left twist ``xi = (w, v)``
    at ``T`` (``dt = -[t]_x w + v``, ``shared_shift.pose_error_parts``)."""
    w, v = np.asarray(xi[:3]), np.asarray(xi[3:])
    return math.degrees(float(np.linalg.norm(w))), 100.0 * float(np.linalg.norm(np.cross(w, T[:3, 3]) + v))


def parts_rt(T: np.ndarray, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The twist's rotation (deg, [3]) and translation change (cm, [3])."""
    w, v = np.asarray(xi[:3]), np.asarray(xi[3:])
    return np.degrees(w), 100.0 * (np.cross(w, T[:3, 3]) + v)


def cosine(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    den = float(np.linalg.norm(a) * np.linalg.norm(b))
    return float(a @ b) / den if den > 0 else math.nan


def pooled_split(items, draws: int = 200, seed: int = 0) -> dict:
    """Common share of the term's shift pooled over pairs (§3.32): ``items`` is a list of ``(T,
    g [P, 6], H [P, 6, 6])``; per pair ``nerfels.solve.shared_shift`` (split halves, the clustered
    sandwich), then ``sum d_A . d_B / sum |d|^2`` and ``1 - sum tr S / sum |d|^2`` in the rotation
    (deg) and translation (cm) metrics, and the median share of the pull energy one shift explains."""
    from nerfels.solve.shared_shift import pose_error_parts, shared_shift

    acc = {k: {"n2": 0.0, "split": 0.0, "var": 0.0} for k in ("r", "t")}
    expl, used = [], 0
    for T, g, H in items:
        if len(g) < 4:
            continue
        s = shared_shift(g, H, parts=pose_error_parts(T), draws=draws, seed=seed)
        used += 1
        expl.append(s.explained)
        for k in ("r", "t"):
            p = s.parts[k]
            acc[k]["n2"] += p["norm2"]
            acc[k]["split"] += p["common_norm2_split"]
            acc[k]["var"] += p["specific_var"]
    out = {"pairs": used, "explained_median": statistics.median(expl) if expl else math.nan}
    for k, a in acc.items():
        out[f"split_{k}"] = a["split"] / a["n2"] if a["n2"] > 0 else math.nan
        out[f"sandwich_{k}"] = 1.0 - a["var"] / a["n2"] if a["n2"] > 0 else math.nan
        # rms sizes a pair: the whole shift, its common part (split halves) and the specific part
        out[f"rms_{k}"] = math.sqrt(a["n2"] / used) if used else math.nan
        out[f"rms_common_{k}"] = math.sqrt(max(a["split"], 0.0) / used) if used else math.nan
        out[f"rms_specific_{k}"] = math.sqrt(a["var"] / used) if used else math.nan
    return out


def subset_scaling(T: np.ndarray, g: np.ndarray, H: np.ndarray, k: int = 6, draws: int = 200,
                   seed: int = 0) -> tuple[float, float, float, float]:
    """``(R_k, t_k, R_all, t_all)``: the median size (deg, cm) of the term's first-order shift over
    ``draws`` seeded random ``k``-subsets of a pair's patches, and the size over all of them (the
    first-order view of docs/results.md §3.60's 6 -> 24: independent pulls shrink as ``N^-1/2``,
    a common one does not)."""
    rng = np.random.default_rng(seed)
    sizes = [shift_size(T, term_shift(g[idx], H[idx]))
             for idx in (rng.choice(len(g), size=k, replace=False) for _ in range(draws))]
    full = shift_size(T, term_shift(g, H))
    return float(np.median([x[0] for x in sizes])), float(np.median([x[1] for x in sizes])), full[0], full[1]


# ----------------------------------------------------------------------------- collection

def _captured(method: str, a, pair):
    """``(result, capture)``: ``method`` from the truth, one LM step, photometric only."""
    import dataclasses

    from nerfels.methods import MethodContext
    from nerfels.methods.stages import RefinementCapture
    from nerfels.pipeline import MethodSpec, prepare_pair

    opts = {"preset": "noise", "reprojection": "false", "iters": "1", "n_select": str(a.n)}
    for o in a.option:
        k, v = o.split("=", 1)
        opts[k] = v
    if method != "nerfels":  # the oracle takes no Nerfels option
        opts = {k: v for k, v in opts.items() if k in ("preset", "reprojection", "iters", "n_select", "grid")}
    ctx = MethodContext(features="sift", model_path=Path(a.model) if method == "nerfels" else None, seed=0,
                        options=opts, start="gt")
    cap = RefinementCapture()
    memo = inv = None
    if a.match_cache:
        from nerfels.methods.memo import PnPMemo

        memo = PnPMemo(root=a.match_cache)
    if a.inversion_cache and method == "nerfels":
        from nerfels.eval.inversion_cache import InversionCache
        from nerfels.methods.memo import InversionMemo

        inv = InversionMemo(store=InversionCache(a.inversion_cache))
    ctx = dataclasses.replace(ctx, refinement_capture=cap, pnp_memo=memo, inversion_memo=inv)
    res = prepare_pair(pair, MethodSpec(method, ctx)).estimate()
    return res, cap


def _rms(x: np.ndarray, m: np.ndarray) -> list:  # [P, S, 3], [P, S] -> [P] RMS over the masked components
    out = []
    for p in range(x.shape[0]):
        v = x[p][m[p]]
        out.append(float(np.sqrt((v**2).mean())) if v.size else None)
    return out


def _pair(a, ref: str, query: str) -> dict:
    import torch

    from nerfels.geometry.camera import PinholeCamera
    from nerfels.geometry.numpy_ops import nearest_rigid
    from nerfels.pipeline import open_pair
    from nerfels.solve.fidelity import grid_spacing, prefilter_sigmas, prefiltered_samples
    from nerfels.solve.information import pose_information
    from nerfels.solve.nerfel_patches import NerfelPatches
    from nerfels.solve.patches import image_tensor, sample_bilinear
    from nerfels.solve.splat import SplatConfig, SplatPatches

    t0 = time.process_time()
    pair = open_pair(a.dataset, ref, query)
    resN, capN = _captured("nerfels", a, pair)
    resS, capS = _captured("simulated", a, pair)
    if capN.patch_model is None or capS.patch_model is None:
        return {"ref": ref, "query": query, "error": f"no patches ({resN.status}: {resN.reason}; {resS.status})"}
    pm, ps = capN.patch_model, capS.patch_model
    selN = np.asarray(resN.extras["selected"], float)
    selS = np.asarray(resS.extras["selected"], float)
    same = len(selN) == len(selS) and np.allclose(selN, selS)
    T = torch.from_numpy(nearest_rigid(pair.T_query_ref_gt))
    Tn = T.numpy()
    cq = PinholeCamera.from_K(pair.query.K, pair.query.width, pair.query.height)
    cr = PinholeCamera.from_K(pair.ref.K, pair.ref.width, pair.ref.height)
    qimg, rimg = image_tensor(pair.query.rgb), image_tensor(pair.ref.rgb)
    centres_N = pm.T_ref_nerfel[:, :3, 3].numpy()
    cfg = SplatConfig(radius=float(pm.render.radius), patch_size=pm.size)
    predN, JN = pm.predict_with_jacobian(T)  # [P, S, 3], [P, S, 3, 6]
    with torch.no_grad():
        son = SplatPatches(rimg, pair.ref.depth, centres_N, cr, cq, cfg)  # the oracle on the Nerfels' pixels
        son.uv, son.inside = pm.uv.clone(), pm.inside.clone()
        pS = son.predict(T)
        obs, ins = sample_bilinear(qimg, pm.uv)
        # the reference view: the Nerfel where it was inverted, and the oracle splatted into its own camera
        I4 = torch.eye(4, dtype=torch.float64)
        nref = NerfelPatches(pm.decoder, pm._codes, pm.T_ref_nerfel, I4, cr, pm.render, baked=pm.baked,
                             patch_size=pm.size, background=pm.background, density=pm.density, colour=pm.colour,
                             view_dirs=pm.view_dirs)
        pNr = nref.predict(I4)
        sref = SplatPatches(rimg, pair.ref.depth, centres_N, cr, cr, cfg)
        sref.uv, sref.inside = nref.uv.clone(), nref.inside.clone()
        pSr = sref.predict(I4)
        obs_r, ins_r = sample_bilinear(rimg, nref.uv)
        # the same samples through a Gaussian of 0.35 x each patch's grid spacing (§3.34's prefilter)
        qpf = prefiltered_samples(qimg, pm.uv, prefilter_sigmas(pm.uv, pm.patch_shape, 0.35))[0]
        qrpf = prefiltered_samples(rimg, nref.uv, prefilter_sigmas(nref.uv, nref.patch_shape, 0.35))[0]
        qpf, qrpf = qpf.numpy().astype(np.float64), qrpf.numpy().astype(np.float64)
    cN, cS, q = (predN.colour.numpy().astype(np.float64), pS.colour.numpy().astype(np.float64),
                 obs.numpy().astype(np.float64))
    J = JN.numpy().astype(np.float64)
    mN = (predN.mask & pm.inside & ins).numpy()
    mS = (pS.mask & pm.inside & ins).numpy()
    both = mN & mS
    g_N, H_N = normal_equations(J, cN - q, mN)  # the Nerfels as the solver sees them (own mask)
    g_Nb, H_Nb = normal_equations(J, cN - q, both)
    # g_N = g_A + g_B + g_C exactly: over the rows both masks keep, the Nerfel's render error
    # against the oracle (A) and the oracle's residual through the Nerfels' Jacobian (B); over the
    # rows only the Nerfel's mask keeps (where the oracle's cloud has no surface), its residual (C)
    g_A, _ = normal_equations(J, cN - cS, both)
    g_B, _ = normal_equations(J, cS - q, both)
    g_C, _ = normal_equations(J, cN - q, mN & ~mS)
    # the oracle as a problem of its own on the Nerfels' centres and pixels (S@N)
    probSN, _ = capN.stage.problem(capN.st, capN.query, son)
    infoSN = pose_information(probSN, T)
    gSN = np.array([p.gradient for p in infoSN.patches])
    HSN = np.array([p.hessian for p in infoSN.patches])
    probN, _ = capN.problem()
    infoN = pose_information(probN, T)
    check = float(np.max(np.abs(term_shift(g_N, H_N) - np.asarray(infoN.terms["photometric"].shift))))
    probS, _ = capS.problem()
    infoS = pose_information(probS, T)
    gS = np.array([p.gradient for p in infoS.patches])
    HS = np.array([p.hessian for p in infoS.patches])
    cNr, cSr, qr = (pNr.colour.numpy().astype(np.float64), pSr.colour.numpy().astype(np.float64),
                    obs_r.numpy().astype(np.float64))
    mNr = (pNr.mask & nref.inside & ins_r).numpy()
    mSr = (pSr.mask & nref.inside & ins_r).numpy()
    bothr = mNr & mSr
    L = lambda x: np.asarray(x).tolist()  # noqa: E731
    # what the reference's depth holds at the reference-view pixels only the Nerfel's mask keeps:
    # a surface inside the sphere (the splat's rim), the sphere empty along the ray (the surface
    # beyond it or in front: the Nerfel's alpha where the scene has none), or no depth (a hole)
    uvr = nref.uv.numpy()
    D = np.asarray(pair.ref.depth, np.float64)
    iu = np.clip(np.rint(uvr[..., 0]).astype(int), 0, D.shape[1] - 1)
    iv = np.clip(np.rint(uvr[..., 1]).astype(int), 0, D.shape[0] - 1)
    z = D[iv, iu]  # [P, S]
    Kr = np.asarray(pair.ref.K, np.float64)
    X = np.stack([(uvr[..., 0] - Kr[0, 2]) / Kr[0, 0], (uvr[..., 1] - Kr[1, 2]) / Kr[1, 1], np.ones_like(z)], -1) * z[..., None]
    dist = np.linalg.norm(X - centres_N[:, None, :], axis=-1)
    valid_z = np.isfinite(z) & (z > 0)
    in_sphere = valid_z & (dist < float(pm.render.radius))
    only_r = mNr & ~mSr
    behind = np.linalg.norm(X, axis=-1) > np.linalg.norm(centres_N, axis=1)[:, None]  # beyond the sphere: free
    out_s = only_r & valid_z & ~in_sphere
    ref_classes = {"inside": L((only_r & in_sphere).sum(1)), "free": L((out_s & behind).sum(1)),
                   "occluded": L((out_s & ~behind).sum(1)), "hole": L((only_r & ~valid_z).sum(1))}
    # the inversion's move of each Nerfel from its keypoint's lifted point (reference camera, metres)
    lifted = np.asarray(ps.centres, float) if same else None
    off = None if lifted is None else (centres_N - lifted)
    ray = None if lifted is None else lifted / np.linalg.norm(lifted, axis=1, keepdims=True)
    return {
        "ref": ref, "query": query, "n": a.n, "options": a.option, "same_keypoints": bool(same),
        "n_nerfels": int(pm.n_patches), "n_oracle": int(ps.n_patches),
        "skipped": len(resN.extras.get("skipped", [])), "T_gt": L(Tn),
        "T_pnp": L(np.asarray(capN.st.pnp.T_query_ref, float)),
        "pnp_r_deg": None, "check_shift_max_abs": check,
        "mask_N": L(mN.sum(1)), "mask_S": L(mS.sum(1)), "mask_both": L(both.sum(1)),
        "rms_N_q": _rms(cN - q, both), "rms_S_q": _rms(cS - q, both), "rms_N_S": _rms(cN - cS, both),
        "rms_N_q_own": _rms(cN - q, mN),
        "rms_ref_N": _rms(cNr - qr, bothr), "rms_ref_S": _rms(cSr - qr, bothr), "rms_ref_N_own": _rms(cNr - qr, mNr),
        "inv_photometric_error": [r["photometric_error"] for r in resN.extras.get("inversion", [])],
        "inv_alpha_error": [r["alpha_error"] for r in resN.extras.get("inversion", [])],
        "g_N": L(g_N), "H_N": L(H_N), "g_Nb": L(g_Nb), "H_Nb": L(H_Nb), "g_A": L(g_A), "g_B": L(g_B),
        "g_C": L(g_C), "g_S": L(gS), "H_S": L(HS), "g_SN": L(gSN), "H_SN": L(HSN),
        "rms_N_q_pf": _rms(cN - qpf, both), "rms_S_q_pf": _rms(cS - qpf, both),
        "rms_ref_N_pf": _rms(cNr - qrpf, bothr), "rms_ref_S_pf": _rms(cSr - qrpf, bothr),
        "spacing_px": L(grid_spacing(pm.uv, pm.patch_shape)),
        "only_N_q": L((mN & ~mS).sum(1)), "only_S_q": L((mS & ~mN).sum(1)), "rms_onlyN_q": _rms(cN - q, mN & ~mS),
        "only_N_ref": L(only_r.sum(1)), "mask_N_ref": L(mNr.sum(1)), "mask_S_ref": L(mSr.sum(1)),
        "rms_onlyN_ref": _rms(cNr - qr, only_r), "ref_classes_onlyN": ref_classes,
        "shift_N_info": L(infoN.terms["photometric"].shift), "shift_S_info": L(infoS.terms["photometric"].shift),
        "offset_m": None if off is None else L(off),
        "offset_along_ray_m": None if off is None else L((off * ray).sum(1)),
        "cpu_s": time.process_time() - t0,
    }


def collect(a) -> int:
    from nerfels.numerics import set_threads

    set_threads(1, "--threads")
    out = Path(a.out)
    done = set()
    if out.exists():
        done = {(r["ref"], r["query"]) for r in map(json.loads, out.read_text().splitlines())}
    with open(a.pairs) as f:
        pairs = [(r["ref"], r["query"]) for r in csv.DictReader(f)][: a.max_pairs]
    for ref, query in pairs:
        if (ref, query) in done:
            continue
        try:
            rec = _pair(a, ref, query)
        except Exception as e:  # a pair the methods cannot solve is reported, not fatal
            rec = {"ref": ref, "query": query, "error": f"{type(e).__name__}: {e}"}
        with open(out, "a") as f:
            f.write(json.dumps(rec) + "\n")
        if "error" in rec:
            print(f"{ref}->{query}: {rec['error']}", flush=True)
        else:
            print(f"{ref}->{query}: {rec['n_nerfels']} patches, same keypoints {rec['same_keypoints']}, "
                  f"check {rec['check_shift_max_abs']:.1e}, cpu {rec['cpu_s']:.1f} s", flush=True)
    return 0


# ----------------------------------------------------------------------------- converged, rows dropped

class MaskedPatches:
    """A patch model whose mask is further cut to ``keep [P, S]`` (fixed pixels): the Nerfels on
    the rows the oracle's coverage keeps at the truth (a diagnostic: the truth picks the rows)."""

    def __init__(self, model, keep):
        self._model, self._keep = model, keep

    def __getattr__(self, name):
        return getattr(self._model, name)

    def _cut(self, pred):
        from nerfels.solve.patches import PatchPrediction

        return PatchPrediction(uv=pred.uv, colour=pred.colour, mask=pred.mask & self._keep)

    def predict(self, T):
        return self._cut(self._model.predict(T))

    def predict_retaining(self, T):
        return self._cut(self._model.predict_retaining(T))

    def predict_with_jacobian(self, T):
        pred, J = self._model.predict_with_jacobian(T)
        return self._cut(pred), J


def refine_variants(a) -> int:
    """Per pair, LM to convergence from the truth (the ``noise`` preset's 50 iterations, photometric
    only) of: ``plain`` the Nerfels as ``nerfels eval`` runs them (a check against a saved run),
    ``masked`` the Nerfels on the rows the oracle's coverage keeps (part C dropped), ``oracle-on-N``
    the oracle splatted on the Nerfels' centres and pixels; each into ``OUT/<variant>/results.json``
    (``nerfels compare`` reads it)."""
    import dataclasses

    import torch

    from nerfels.geometry.camera import PinholeCamera
    from nerfels.geometry.numpy_ops import nearest_rigid
    from nerfels.geometry.se3 import pose_errors
    from nerfels.methods.refine import JointRefinement
    from nerfels.numerics import set_threads
    from nerfels.pipeline import open_pair
    from nerfels.solve.patches import image_tensor
    from nerfels.solve.splat import SplatConfig, SplatPatches

    set_threads(1, "--threads")
    with open(a.pairs) as f:
        pairs = [(r["ref"], r["query"]) for r in csv.DictReader(f)][: a.max_pairs]
    variants = a.variants.split(",")
    out = {v: [] for v in variants}
    for ref, query in pairs:
        t0 = time.process_time()
        pair = open_pair(a.dataset, ref, query)
        resN, capN = _captured("nerfels", a, pair)
        if capN.patch_model is None:
            for v in variants:
                out[v].append({"ref": ref, "query": query, "status": "failed", "reason": resN.reason,
                               "r_err_deg": None, "t_err_m": None})
            print(f"{ref}->{query}: failed", flush=True)
            continue
        pm = capN.patch_model
        T = torch.from_numpy(nearest_rigid(pair.T_query_ref_gt))
        cr = PinholeCamera.from_K(pair.ref.K, pair.ref.width, pair.ref.height)
        cq = PinholeCamera.from_K(pair.query.K, pair.query.width, pair.query.height)
        son = SplatPatches(image_tensor(pair.ref.rgb), pair.ref.depth, pm.T_ref_nerfel[:, :3, 3].numpy(), cr, cq,
                           SplatConfig(radius=float(pm.render.radius), patch_size=pm.size))
        son.uv, son.inside = pm.uv.clone(), pm.inside.clone()
        with torch.no_grad():
            keep = son.predict(T).mask.clone()
        joint = dataclasses.replace(capN.joint, iters=a.iters)
        models = {"plain": pm, "masked": MaskedPatches(pm, keep), "oracle-on-N": son}
        line = []
        for v in variants:
            res = JointRefinement(joint).refine(capN.st, capN.query, models[v])
            t_err, r_err = pose_errors(torch.from_numpy(np.asarray(res.T_query_ref, np.float64)), T)
            out[v].append({"ref": ref, "query": query, "status": "ok", "reason": "", "r_err_deg": float(r_err),
                           "t_err_m": float(t_err), "T_query_ref": np.asarray(res.T_query_ref).tolist(),
                           "extras": {"n_selected": int(pm.n_patches), "iterations": int(res.iterations),
                                      "rows_kept": int(keep.sum()) if v == "masked" else None}})
            line.append(f"{v} {float(r_err):.3f} deg / {100 * float(t_err):.2f} cm ({res.iterations} it)")
        print(f"{ref}->{query}: " + "; ".join(line) + f"; cpu {time.process_time() - t0:.1f} s", flush=True)
        for v in variants:  # rewritten after every pair: a cut run keeps what it finished
            d = Path(a.out) / v
            d.mkdir(parents=True, exist_ok=True)
            doc = {"dataset": a.dataset, "pairs_file": a.pairs, "method": f"nerfels-{v}", "features": "sift",
                   "config": {"method": f"nerfels-{v}", "options": {"n_select": str(a.n), "variant": v},
                              "start": "gt"},
                   "complete": len(out[v]) == len(pairs), "pairs": out[v]}
            tmp = d / "results.json.tmp"
            tmp.write_text(json.dumps(doc))
            tmp.replace(d / "results.json")
    return 0


# ----------------------------------------------------------------------------- report

def _med(v) -> float:
    v = [x for x in v if x is not None and math.isfinite(x)]
    return statistics.median(v) if v else math.nan


def _drifts(spec: list[str], poses: dict | None = None) -> dict[str, dict]:
    """``{name: {(ref, query): (R deg, t cm)}}`` of ``NAME=RUN`` runs; ``poses`` (when given)
    gains ``{name: {(ref, query): T_query_ref [4, 4]}}``."""
    out = {}
    for s in spec:
        name, run = s.split("=", 1)
        d = json.loads((Path(run) / "results.json").read_text())
        ok = [p for p in d["pairs"] if p.get("status") == "ok"]
        out[name] = {(p["ref"], p["query"]): (p["r_err_deg"], 100 * p["t_err_m"]) for p in ok}
        if poses is not None:
            poses[name] = {(p["ref"], p["query"]): np.asarray(p["T_query_ref"], float) for p in ok}
    return out


def end_geometry(T: np.ndarray, T_a: np.ndarray, T_b: np.ndarray) -> dict:
    """Where run ``a`` ended against run ``b`` (both from the truth ``T``): the cosine of their
    offsets from the truth (rotation deg, translation cm), ``a``'s offset along ``b``'s as a
    fraction of ``b``'s, and ``a``'s rotation offset perpendicular to ``b``'s (deg)."""
    import torch

    from nerfels.geometry.se3 import se3_inverse, se3_log

    def off(X):
        return parts_rt(T, se3_log(torch.from_numpy(X) @ se3_inverse(torch.from_numpy(T))).numpy())

    (ar, at), (br, bt) = off(T_a), off(T_b)
    along_r = float(ar @ br) / max(float(br @ br), 1e-300)
    return {"cos_r": cosine(ar, br), "cos_t": cosine(at, bt), "along_r": along_r,
            "along_t": float(at @ bt) / max(float(bt @ bt), 1e-300),
            "perp_r_deg": float(np.linalg.norm(ar - along_r * br))}


def report(files: list[str], drift: list[str], pnp: str | None = None) -> int:
    rows = [json.loads(line) for f in files for line in Path(f).read_text().splitlines()]
    rows = [r for r in rows if "error" not in r]
    poses: dict = {}
    dr = _drifts(drift, poses)
    A = lambda r, k: np.asarray(r[k], float)  # noqa: E731
    print(f"pairs: {len(rows)}; same keypoints on {sum(r['same_keypoints'] for r in rows)}; patches a pair "
          f"Nerfels {_med([r['n_nerfels'] for r in rows])} (range {min(r['n_nerfels'] for r in rows)}-"
          f"{max(r['n_nerfels'] for r in rows)}), oracle {_med([r['n_oracle'] for r in rows])}; skipped "
          f"{sum(r['skipped'] for r in rows)}; largest |shift - pose_information's| "
          f"{max(r['check_shift_max_abs'] for r in rows):.1e}")
    # 1. render errors, per patch
    cat = lambda k: [x for r in rows for x in r[k]]  # noqa: E731
    print("\n| per patch (median over all patches; colour RMS, [0, 1] scale) | query | reference |")
    print("|---|---|---|")
    print(f"| Nerfel - observed | {_med(cat('rms_N_q')):.4f} | {_med(cat('rms_ref_N')):.4f} |")
    print(f"| oracle (splat on the Nerfel's pixels) - observed | {_med(cat('rms_S_q')):.4f} | {_med(cat('rms_ref_S')):.4f} |")
    print(f"| Nerfel - oracle | {_med(cat('rms_N_S')):.4f} | – |")
    print(f"| Nerfel - observed, the Nerfel's own mask | {_med(cat('rms_N_q_own')):.4f} | {_med(cat('rms_ref_N_own')):.4f} |")
    print(f"| Nerfel - observed, query prefiltered 0.35 x spacing | {_med(cat('rms_N_q_pf')):.4f} | {_med(cat('rms_ref_N_pf')):.4f} |")
    print(f"| oracle - observed, prefiltered | {_med(cat('rms_S_q_pf')):.4f} | {_med(cat('rms_ref_S_pf')):.4f} |")
    print(f"| grid spacing (px, median) | {_med(cat('spacing_px')):.1f} | |")
    ratio_q = _med([n / s for r in rows for n, s in zip(r["rms_N_q"], r["rms_S_q"]) if n and s])
    ratio_r = _med([n / s for r in rows for n, s in zip(r["rms_ref_N"], r["rms_ref_S"]) if n and s])
    print(f"| Nerfel / oracle RMS, per patch (median) | {ratio_q:.2f} | {ratio_r:.2f} |")
    print(f"| pixels both masks keep a patch (median; Nerfel's own / oracle's) | {_med(cat('mask_both'))} "
          f"({_med(cat('mask_N'))} / {_med(cat('mask_S'))}) | |")
    print(f"| inversion photometric error (the fit's own, median) / alpha error | {_med(cat('inv_photometric_error')):.4f}"
          f" / {_med(cat('inv_alpha_error')):.3f} | |")
    if rows[0].get("offset_m") is not None:
        offs = np.concatenate([A(r, "offset_m") for r in rows if r.get("offset_m") is not None])
        along = cat("offset_along_ray_m")
        print(f"| Nerfel centre - lifted keypoint (mm): median \\|offset\\| {1000 * _med(np.linalg.norm(offs, axis=1)):.1f}, "
              f"along the ray median {1000 * _med(along):+.1f} | | |")
    # 2. shifts: term, parts, sizes
    print("\n| first-order shift at the truth (median over pairs, R deg / t cm) | shift | converged drift |")
    print("|---|---|---|")
    for lab, gk, hk in (("Nerfels (own mask; = pose_information's)", "g_N", "H_N"),
                        ("Nerfels on the rows both masks keep", "g_Nb", "H_Nb"),
                        ("  part A: the Nerfel's render error against the oracle (N - S@N)", "g_A", "H_Nb"),
                        ("  part B: the oracle's residual through the Nerfels' Jacobian (S@N - q)", "g_B", "H_Nb"),
                        ("Nerfels, own mask, part A (metric H_N)", "g_A", "H_N"),
                        ("Nerfels, own mask, part B (metric H_N)", "g_B", "H_N"),
                        ("Nerfels, own mask, part C: rows outside the oracle's mask (metric H_N)", "g_C", "H_N"),
                        ("oracle on the Nerfels' centres and pixels (S@N, its own problem)", "g_SN", "H_SN"),
                        ("oracle (`simulated`, its own problem)", "g_S", "H_S")):
        sz = [shift_size(A(r, "T_gt"), term_shift(A(r, gk), A(r, hk))) for r in rows]
        dname = {"g_N": "N", "g_S": "S"}.get(gk)
        dd = ""
        if dname:
            for name, m in dr.items():
                if name.startswith(dname):
                    v = [m[(r["ref"], r["query"])] for r in rows if (r["ref"], r["query"]) in m]
                    dd += f"{name}: {_med([x[0] for x in v]):.3f} / {_med([x[1] for x in v]):.2f} ({len(v)}) "
        print(f"| {lab} | {_med([s[0] for s in sz]):.3f} / {_med([s[1] for s in sz]):.2f} | {dd or '–'} |")
    # how the parts make the Nerfels' shift: each part's projection on it, d_X . d_N / |d_N|^2 in the
    # rotation (deg) and translation (cm) metrics (A + B + C = 1 pair by pair), pooled over the pairs
    # (sum of the dots over sum of |d_N|^2) and the median of the pairs
    num = {k: {"r": 0.0, "t": 0.0} for k in "ABC"}
    den = {"r": 0.0, "t": 0.0}
    per = {k: {"r": [], "t": []} for k in "ABC"}
    cosNS_r, cosNS_t = [], []
    for r in rows:
        T = A(r, "T_gt")
        Hp = pinv(A(r, "H_N").sum(0))
        dN = parts_rt(T, -Hp @ A(r, "g_N").sum(0))
        for k in "ABC":
            dX = parts_rt(T, -Hp @ A(r, "g_" + k).sum(0))
            for m, i_ in (("r", 0), ("t", 1)):
                num[k][m] += float(dX[i_] @ dN[i_])
                per[k][m].append(float(dX[i_] @ dN[i_]) / max(float(dN[i_] @ dN[i_]), 1e-300))
        for m, i_ in (("r", 0), ("t", 1)):
            den[m] += float(dN[i_] @ dN[i_])
        rs, ts = parts_rt(T, term_shift(A(r, "g_S"), A(r, "H_S")))
        cosNS_r.append(cosine(dN[0], rs))
        cosNS_t.append(cosine(dN[1], ts))
    print("\n| part of the Nerfels' shift (its projection on the shift; the three sum to 1) | pooled R / t | median of the pairs R / t |")
    print("|---|---|---|")
    for k, lab in (("A", "A: the Nerfel's render error against the oracle"), ("B", "B: the oracle's own residual"),
                   ("C", "C: rows outside the oracle's mask")):
        print(f"| {lab} | {num[k]['r'] / den['r']:.2f} / {num[k]['t'] / den['t']:.2f} | "
              f"{_med(per[k]['r']):.2f} / {_med(per[k]['t']):.2f} |")
    print(f"\ncos(Nerfels' shift, the oracle's) median R {_med(cosNS_r):+.2f} / t {_med(cosNS_t):+.2f}")
    # what the reference's depth holds where only the Nerfel's mask reaches (reference view)
    if rows and "ref_classes_onlyN" in rows[0]:
        tot = {k: sum(sum(r["ref_classes_onlyN"][k]) for r in rows) for k in rows[0]["ref_classes_onlyN"]}
        n_only, n_mask = sum(sum(r["only_N_ref"]) for r in rows), sum(sum(r["mask_N_ref"]) for r in rows)
        print(f"reference view: the Nerfels' masks hold {n_mask} samples, {n_only} ({n_only / n_mask:.0%}) outside the "
              f"oracle's; of those: " + ", ".join(f"{k} {v / max(n_only, 1):.0%}" for k, v in tot.items())
              + f"; RMS there: query {_med(cat('rms_onlyN_q')):.4f}, reference {_med(cat('rms_onlyN_ref')):.4f}")
    # per pair: part C's share against the converged drifts
    if dr:
        from scipy.stats import spearmanr

        c_share = {(r["ref"], r["query"]): p for r, p in zip(rows, per["C"]["r"])}
        for name, m in dr.items():
            keys = [k for k in c_share if k in m]
            if len(keys) >= 5:
                rho, pv = spearmanr([c_share[k] for k in keys], [m[k][0] for k in keys])
                print(f"Spearman(part C's share of R, {name}'s drift R) over {len(keys)} pairs: {rho:+.2f} (p {pv:.2f})")
    # 3. how the per-patch shifts combine
    print("\n| pooled over the pairs | common share R / t (split halves) | (sandwich) | rms shift R / t | "
          "rms common R / t | rms specific R / t | pull energy one shift explains (median) |")
    print("|---|---|---|---|---|---|---|")
    for lab, gk, hk in (("Nerfels", "g_N", "H_N"), ("Nerfels, part A (render error)", "g_A", "H_N"),
                        ("Nerfels, part B (data)", "g_B", "H_N"), ("Nerfels, part C (outside the oracle's mask)", "g_C", "H_N"),
                        ("oracle on the Nerfels' pixels (S@N)", "g_SN", "H_SN"), ("oracle", "g_S", "H_S")):
        s = pooled_split([(A(r, "T_gt"), A(r, gk), A(r, hk)) for r in rows])
        print(f"| {lab} ({s['pairs']} pairs) | {s['split_r']:.2f} / {s['split_t']:.2f} | {s['sandwich_r']:.2f} / "
              f"{s['sandwich_t']:.2f} | {s['rms_r']:.3f} / {s['rms_t']:.2f} | {s['rms_common_r']:.3f} / "
              f"{s['rms_common_t']:.2f} | {s['rms_specific_r']:.3f} / {s['rms_specific_t']:.2f} | "
              f"{s['explained_median']:.2f} |")
    # each shift against PnP's offset from the truth (the file truth's own error as the keypoints read it)
    if pnp:
        import torch

        from nerfels.geometry.se3 import se3_inverse, se3_log

        P_ = {(p_["ref"], p_["query"]): np.asarray(p_["T_query_ref"], float)
              for p_ in json.loads((Path(pnp) / "results.json").read_text())["pairs"] if p_.get("status") == "ok"}
        print("\n| cos(first-order shift, the truth's offset to PnP), median of the pairs | R | t | pairs > 0.5 R / t |")
        print("|---|---|---|---|")
        for lab, gk, hk in (("Nerfels", "g_N", "H_N"), ("Nerfels, part A", "g_A", "H_N"), ("Nerfels, part B", "g_B", "H_N"),
                            ("Nerfels, part C", "g_C", "H_N"), ("oracle", "g_S", "H_S")):
            cr_, ct_ = [], []
            for r in rows:
                key = (r["ref"], r["query"])
                if key not in P_:
                    continue
                T = A(r, "T_gt")
                xi = se3_log(torch.from_numpy(P_[key]) @ se3_inverse(torch.from_numpy(T))).numpy()
                pr, pt = parts_rt(T, xi)
                d = parts_rt(T, term_shift(A(r, gk), A(r, hk)))
                cr_.append(cosine(d[0], pr))
                ct_.append(cosine(d[1], pt))
            print(f"| {lab} ({len(cr_)} pairs) | {_med(cr_):+.2f} | {_med(ct_):+.2f} | "
                  f"{sum(c > 0.5 for c in cr_)} / {sum(c > 0.5 for c in ct_)} |")
    # where the converged runs end against each other (from the truth): NAME_A~NAME_B over --drift names
    names = [n for n in poses if n != "S24"]
    if "S24" in poses and names:
        print("\n| converged end against the oracle's (S24), median of the pairs | cos R / t | along the oracle's, fraction R / t | perpendicular R (deg) |")
        print("|---|---|---|---|")
        for n in names:
            v = [end_geometry(A(r, "T_gt"), poses[n][k], poses["S24"][k]) for r in rows
                 for k in [(r["ref"], r["query"])] if k in poses[n] and k in poses["S24"]]
            if v:
                print(f"| {n} ({len(v)} pairs) | {_med([x['cos_r'] for x in v]):+.2f} / {_med([x['cos_t'] for x in v]):+.2f} | "
                      f"{_med([x['along_r'] for x in v]):.2f} / {_med([x['along_t'] for x in v]):.2f} | "
                      f"{_med([x['perp_r_deg'] for x in v]):.3f} |")
    # 6 of a pair's patches against all of them (pairs with at least 12)
    print("\n| first-order shift: 6 random patches of a pair against all (pairs with >= 12; medians) | 6: R deg / t cm | all: R / t | all / 6, median of the pairs R / t |")
    print("|---|---|---|---|")
    for lab, gk, hk in (("Nerfels", "g_N", "H_N"), ("Nerfels, part A", "g_A", "H_N"), ("Nerfels, part B", "g_B", "H_N"),
                        ("Nerfels, part C", "g_C", "H_N"), ("oracle on the Nerfels' pixels", "g_SN", "H_SN"),
                        ("oracle", "g_S", "H_S")):
        v = [subset_scaling(A(r, "T_gt"), A(r, gk), A(r, hk)) for r in rows if len(r[gk]) >= 12]
        if not v:
            continue
        print(f"| {lab} ({len(v)} pairs) | {_med([x[0] for x in v]):.3f} / {_med([x[1] for x in v]):.2f} | "
              f"{_med([x[2] for x in v]):.3f} / {_med([x[3] for x in v]):.2f} | "
              f"{_med([x[2] / x[0] for x in v]):.2f} / {_med([x[3] / x[1] for x in v]):.2f} |")
    # per patch: the shifts' sizes
    print("\n| per patch (median over all patches) | own shift R deg / t cm | rank |")
    print("|---|---|---|")
    for lab, gk, hk in (("Nerfels", "g_N", "H_N"), ("oracle on the Nerfels' pixels", "g_SN", "H_SN"),
                        ("oracle", "g_S", "H_S")):
        sz = [shift_size(A(r, "T_gt"), -pinv(h) @ g) for r in rows for g, h in zip(A(r, gk), A(r, hk))]
        rk = [int(np.linalg.matrix_rank(h, tol=np.abs(h).max() * 1e-9)) for r in rows for h in A(r, hk)]
        print(f"| {lab} | {_med([s[0] for s in sz]):.2f} / {_med([s[1] for s in sz]):.1f} | {_med(rk)} |")
    return 0


def _pair_args(p: argparse.ArgumentParser) -> None:
    """The arguments ``collect`` and ``refine`` share: the dataset, pairs, output and model."""
    p.add_argument("dataset")
    p.add_argument("pairs")
    p.add_argument("out")
    p.add_argument("--model", required=True)
    p.add_argument("--match-cache")
    p.add_argument("--inversion-cache")
    p.add_argument("--n", type=int, default=24)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["refine"]:
        p = argparse.ArgumentParser(description=refine_variants.__doc__.splitlines()[0])
        _pair_args(p)
        p.add_argument("--iters", type=int, default=50)
        p.add_argument("--max-pairs", type=int, default=None)
        p.add_argument("--variants", default="plain,masked,oracle-on-N")
        p.add_argument("--option", action="append", default=[])
        return refine_variants(p.parse_args(argv[1:]))
    if argv[:1] == ["--report"]:
        p = argparse.ArgumentParser()
        p.add_argument("--report", nargs="+")
        p.add_argument("--drift", action="append", default=[])
        p.add_argument("--pnp", default=None, help="a PnP run: each shift against its offset from the truth")
        a = p.parse_args(argv)
        return report(a.report, a.drift, a.pnp)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _pair_args(p)
    p.add_argument("--max-pairs", type=int, default=None)
    p.add_argument("--option", action="append", default=[])
    return collect(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

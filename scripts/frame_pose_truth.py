"""The per-frame corrections a Nerfel training learnt (``nerfels train --frame-pose-lr``) as a
check on the file truth (docs/results.md §3.77).

    python scripts/frame_pose_truth.py MODEL.pt TRUTH.json [--pnp RESULTS.json] [--matches DATA.npz] [--json OUT.json]

For every pair of ``TRUTH.json`` (``nerfels truth``: the file truth ``T_truth`` and the
matches' depth-free optimum ``T_epipolar`` and depth optimum ``T_reprojection`` per pair)
whose two frames both have a learnt correction (the frame had training crops):

* the pair's correction ``D = T' T_truth^-1`` with ``T' = Exp(xi_q)^-1 T_truth Exp(xi_r)``
  (``nerfels.eval.frame_corrections.corrected_relative_pose``, §3.38's convention), and the truth's disagreement with
  the matches ``D_m = T_m T_truth^-1`` (``m`` = epipolar, reprojection): their rotation
  vectors (deg), the angle between them, the component-wise correlation over the pairs, and
  how much of the disagreement the correction removes (``|log(R_m R'^T)|`` against
  ``|log(R_m R_truth^T)|``); the translation direction's angle to the epipolar optimum's
  before and after;
* with ``--pnp``: PnP's rotation / translation error against the truth and against the
  corrected truth ``T'``;
* with ``--matches`` (a ``scripts/gt_floor.py collect`` file of the same pairs): §3.38's
  per-frame correction from the matches (``nerfels.eval.gt_calibrate.fit_frame_corrections``,
  the file's K, its default prior, fitted on all the file's pairs) against the learnt one, per
  frame seen by both (each with its mean over those frames removed: the two gauges differ):
  the component-wise correlation and the angle between the rotation vectors.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np


def rotvec_deg(R: np.ndarray) -> np.ndarray:
    """Rotation vector of ``R`` in degrees ``[3]``."""
    import torch

    from nerfels.geometry.so3 import so3_log

    return np.degrees(so3_log(torch.as_tensor(np.asarray(R, np.float64))).numpy())


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-12 or nb < 1e-12:
        return float("nan")
    return math.degrees(math.acos(float(np.clip(a @ b / (na * nb), -1.0, 1.0))))


def pose_error(T_est: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """Rotation (deg) and translation (cm) of ``T_est`` from ``T_ref``."""
    R = T_est[:3, :3] @ T_ref[:3, :3].T
    return float(np.linalg.norm(rotvec_deg(R))), float(100 * np.linalg.norm(T_est[:3, 3] - T_ref[:3, 3]))


def analyse(model, truth, pnp: str | None = None, matches: str | None = None) -> dict:
    """The module docstring's figures; ``model`` a model file (or a ``FrameCorrections``), ``truth``
    a ``truth.json`` path (or its loaded dict)."""
    from nerfels.eval.frame_corrections import corrected_relative_pose
    from nerfels.train.frame_poses import read_frame_poses

    fc = read_frame_poses(model) if isinstance(model, (str, bytes)) or hasattr(model, "__fspath__") else model
    if fc is None:
        raise SystemExit(f"{model}: trained without frame corrections (--frame-pose-lr)")
    seen = {n for n, o in zip(fc.frame_names, fc.observed) if o}
    tj = json.load(open(truth)) if isinstance(truth, str) else truth
    pnp_T = {}
    if pnp:
        for p in json.load(open(pnp))["pairs"]:
            if p.get("status") == "ok" and p.get("T_query_ref") is not None:
                pnp_T[(p["ref"], p["query"])] = np.asarray(p["T_query_ref"], np.float64)
    rows = []
    for p in tj["pairs"]:
        if p.get("T_truth") is None or not (p["ref"] in seen and p["query"] in seen):
            continue
        T = np.asarray(p["T_truth"], np.float64)
        Tc = corrected_relative_pose(T, fc.of(p["ref"]), fc.of(p["query"]))
        corr = rotvec_deg(Tc[:3, :3] @ T[:3, :3].T)
        row = {"ref": p["ref"], "query": p["query"], "correction_rotvec_deg": corr.tolist(),
               "correction_deg": float(np.linalg.norm(corr)),
               "correction_cm": float(100 * np.linalg.norm(Tc[:3, 3] - T[:3, 3]))}
        for m in ("epipolar", "reprojection"):
            Tm = p.get(f"T_{m}")
            if Tm is None:
                continue
            Tm = np.asarray(Tm, np.float64)
            dis = rotvec_deg(Tm[:3, :3] @ T[:3, :3].T)
            after = rotvec_deg(Tm[:3, :3] @ Tc[:3, :3].T)
            row[m] = {"rotvec_deg": dis.tolist(), "before_deg": float(np.linalg.norm(dis)),
                      "after_deg": float(np.linalg.norm(after)), "angle_to_correction_deg": angle_deg(corr, dis)}
            if m == "epipolar":
                row[m]["t_dir_before_deg"] = angle_deg(T[:3, 3], Tm[:3, 3])
                row[m]["t_dir_after_deg"] = angle_deg(Tc[:3, 3], Tm[:3, 3])
        key = (p["ref"], p["query"])
        if key in pnp_T:
            row["pnp_vs_truth"] = pose_error(pnp_T[key], T)
            row["pnp_vs_corrected"] = pose_error(pnp_T[key], Tc)
        rows.append(row)
    out = {"model": str(model) if isinstance(model, str) else None, "truth": truth if isinstance(truth, str) else None,
           "pnp": pnp, "n_pairs": len(rows), "pairs": rows,
           "median_correction_deg": float(np.median([r["correction_deg"] for r in rows])) if rows else None,
           "median_correction_cm": float(np.median([r["correction_cm"] for r in rows])) if rows else None}
    for m in ("epipolar", "reprojection"):
        have = [r for r in rows if m in r]
        if not have:
            continue
        C = np.array([r["correction_rotvec_deg"] for r in have])
        D = np.array([r[m]["rotvec_deg"] for r in have])
        out[m] = {"n": len(have),
                  "median_disagreement_before_deg": float(np.median([r[m]["before_deg"] for r in have])),
                  "median_disagreement_after_deg": float(np.median([r[m]["after_deg"] for r in have])),
                  "after_smaller": int(sum(r[m]["after_deg"] < r[m]["before_deg"] for r in have)),
                  "median_angle_between_deg": float(np.nanmedian([r[m]["angle_to_correction_deg"] for r in have])),
                  "within_90deg": int(sum(r[m]["angle_to_correction_deg"] < 90 for r in have)),
                  "corr_xyz": [float(np.corrcoef(C[:, k], D[:, k])[0, 1]) for k in range(3)],
                  "corr_all": float(np.corrcoef(C.ravel(), D.ravel())[0, 1]),
                  # the least-squares scale s of D ~ s C (how much of the correction the disagreement holds)
                  "scale": float((C * D).sum() / max((C * C).sum(), 1e-30))}
        if m == "epipolar":
            out[m]["median_t_dir_before_deg"] = float(np.median([r[m]["t_dir_before_deg"] for r in have]))
            out[m]["median_t_dir_after_deg"] = float(np.median([r[m]["t_dir_after_deg"] for r in have]))
    have = [r for r in rows if "pnp_vs_truth" in r]
    if have:
        a, b = np.array([r["pnp_vs_truth"] for r in have]), np.array([r["pnp_vs_corrected"] for r in have])
        out["pnp"] = {"n": len(have), "vs_truth_deg_cm": np.median(a, 0).tolist(),
                      "vs_corrected_deg_cm": np.median(b, 0).tolist(),
                      "nearer_corrected_r": int((b[:, 0] < a[:, 0]).sum()), "nearer_corrected_t": int((b[:, 1] < a[:, 1]).sum())}
    if matches:
        out["matches_fit"] = matches_fit(fc, matches)
    return out


def matches_fit(fc, data: str) -> dict:
    """The learnt corrections against §3.38's per-frame fit from the matches (module docstring)."""
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
    from gt_calibrate import load_pairs

    from nerfels.eval.gt_calibrate import CameraModel, fit_frame_corrections

    pairs, K = load_pairs(data)
    fit = fit_frame_corrections(pairs, CameraModel.from_K(K))
    seen = {n for n, o in zip(fc.frame_names, fc.observed) if o}
    names = sorted(n for n in fit.xi if n in seen)
    A = np.array([fc.of(n) for n in names])
    M = np.array([fit.xi[n] for n in names])
    A0, M0 = A - A.mean(0), M - M.mean(0)
    ang = [angle_deg(a[:3], m[:3]) for a, m in zip(A0, M0)]
    return {"n_frames": len(names), "status": fit.status,
            "matches_rot_median_deg": float(np.degrees(np.median(np.linalg.norm(M0[:, :3], axis=1)))),
            "matches_t_median_cm": float(100 * np.median(np.linalg.norm(M0[:, 3:], axis=1))),
            "learnt_rot_median_deg": float(np.degrees(np.median(np.linalg.norm(A0[:, :3], axis=1)))),
            "learnt_t_median_cm": float(100 * np.median(np.linalg.norm(A0[:, 3:], axis=1))),
            "corr": [float(np.corrcoef(A0[:, k], M0[:, k])[0, 1]) for k in range(6)],
            "corr_rot_all": float(np.corrcoef(A0[:, :3].ravel(), M0[:, :3].ravel())[0, 1]),
            "median_angle_rot_deg": float(np.nanmedian(ang)), "within_90deg": int(sum(x < 90 for x in ang))}


def summary(out: dict) -> str:
    lines = [f"{out['n_pairs']} pairs with both frames corrected; the pairs' corrections median "
             f"{out['median_correction_deg']:.3f} deg / {out['median_correction_cm']:.2f} cm"]
    for m in ("epipolar", "reprojection"):
        if m in out:
            e = out[m]
            lines.append(f"{m}: truth's disagreement {e['median_disagreement_before_deg']:.3f} -> "
                         f"{e['median_disagreement_after_deg']:.3f} deg corrected (smaller on {e['after_smaller']} of "
                         f"{e['n']}); angle between correction and disagreement median {e['median_angle_between_deg']:.0f} "
                         f"deg ({e['within_90deg']} of {e['n']} within 90); correlation x/y/z "
                         + "/".join(f"{c:+.2f}" for c in e["corr_xyz"]) + f", all {e['corr_all']:+.2f}; scale {e['scale']:+.2f}"
                         + (f"; t direction {e['median_t_dir_before_deg']:.2f} -> {e['median_t_dir_after_deg']:.2f} deg"
                            if "median_t_dir_before_deg" in e else ""))
    if "pnp" in out and isinstance(out["pnp"], dict):
        p = out["pnp"]
        lines.append(f"PnP ({p['n']} pairs): against the truth {p['vs_truth_deg_cm'][0]:.3f} deg / {p['vs_truth_deg_cm'][1]:.2f} cm, "
                     f"against the corrected truth {p['vs_corrected_deg_cm'][0]:.3f} deg / {p['vs_corrected_deg_cm'][1]:.2f} cm "
                     f"(nearer on {p['nearer_corrected_r']} / {p['nearer_corrected_t']} of {p['n']})")
    if "matches_fit" in out:
        f = out["matches_fit"]
        lines.append(f"§3.38's per-frame fit from the matches, {f['n_frames']} frames: sizes {f['matches_rot_median_deg']:.3f} deg / "
                     f"{f['matches_t_median_cm']:.2f} cm (learnt {f['learnt_rot_median_deg']:.3f} / {f['learnt_t_median_cm']:.2f}); "
                     "correlation wx/wy/wz/tx/ty/tz " + "/".join(f"{c:+.2f}" for c in f["corr"])
                     + f"; rotation vectors {f['median_angle_rot_deg']:.0f} deg apart (median), {f['within_90deg']} within 90")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model")
    ap.add_argument("truth")
    ap.add_argument("--pnp", default=None)
    ap.add_argument("--matches", default=None, help="a scripts/gt_floor.py collect file of the pairs")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = analyse(a.model, a.truth, a.pnp, a.matches)
    print(summary(out))
    if a.json:
        from nerfels.jsonio import write_json

        write_json(a.json, out, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

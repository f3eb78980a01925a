"""The per-frame corrections a Nerfel training learnt (``nerfels train --frame-pose-lr``) as a
check on the file truth (docs/results.md §3.77).

    python scripts/frame_pose_truth.py MODEL.pt TRUTH.json [--pnp RESULTS.json] [--json OUT.json]

For every pair of ``TRUTH.json`` (``nerfels truth``: the file truth ``T_truth`` and the
matches' depth-free optimum ``T_epipolar`` and depth optimum ``T_reprojection`` per pair)
whose two frames both have a learnt correction (the frame had training crops):

* the pair's correction ``D = T' T_truth^-1`` with ``T' = Exp(xi_q)^-1 T_truth Exp(xi_r)``
  (``nerfels.train.frame_poses.corrected_relative``), and the truth's disagreement with
  the matches ``D_m = T_m T_truth^-1`` (``m`` = epipolar, reprojection): their rotation
  vectors (deg), the angle between them, the component-wise correlation over the pairs, and
  how much of the disagreement the correction removes (``|log(R_m R'^T)|`` against
  ``|log(R_m R_truth^T)|``); the translation direction's angle to the epipolar optimum's
  before and after;
* with ``--pnp``: PnP's rotation / translation error against the truth and against the
  corrected truth ``T'``.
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


def analyse(model: str, truth: str, pnp: str | None = None) -> dict:
    from nerfels.train.frame_poses import corrected_relative, read_frame_poses

    fc = read_frame_poses(model)
    if fc is None:
        raise SystemExit(f"{model}: trained without frame corrections (--frame-pose-lr)")
    seen = {n for n, o in zip(fc.frame_names, fc.observed) if o}
    tj = json.load(open(truth))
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
        Tc = corrected_relative(T, fc.T(p["ref"]), fc.T(p["query"]))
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
    out = {"model": model, "truth": truth, "pnp": pnp, "n_pairs": len(rows), "pairs": rows,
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
    return out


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
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model")
    ap.add_argument("truth")
    ap.add_argument("--pnp", default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = analyse(a.model, a.truth, a.pnp)
    print(summary(out))
    if a.json:
        from nerfels.jsonio import write_json

        write_json(a.json, out, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

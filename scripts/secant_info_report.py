"""docs/results.md §3.49: each term's information and shift at the truth, exact derivative
against secant, from ``nerfels diagnose --fd-step H`` folders.

    python scripts/secant_info_report.py runs/s49/*/diagnosis.json

Groups the files by (renderer option, ``fd_step``) and prints, per pair and as medians
over the pairs: the photometric term's pose standard deviations (the root sum of squares
of the three per-axis ones, rotation in degrees and translation in cm) and shift, exact
and secant, the reprojection term's (exact; its secant is the same to 3 digits, a
smooth term), the ratio of the photometric and reprojection fishers' traces (rotation,
translation), and how much larger the exact photometric fisher's trace is than the
secant's (the Jacobian's mean square, exact over secant).

The keypoints' noise scale is the one the refinement whitens by: 1.4826 MAD of the
inliers' residuals at PnP's own pose, floored at ``sigma_px_min`` (0.25 px), while the
photometric one is measured at the start (here the truth).  So a last column puts the
keypoints on the truth's footing: their residuals' RMS per component at the truth
(``sqrt(cost sigma^2 / 2)``, exact with ``robust=none``: the cost is ``mean |r|^2 /
sigma^2``), their sigmas scaled by it over the scale used, and the photometric secant's
trace ratio against them (information scales as ``1 / sigma^2``)."""

from __future__ import annotations

import json
import sys
from collections import defaultdict

import numpy as np


def rss(v) -> float:
    a = np.asarray([np.inf if x is None else x for x in v], float)
    return float(np.sqrt((a ** 2).sum()))


def figures(terms: dict) -> dict:
    p, r = terms["photometric"], terms["reprojection"]
    Fp, Fr = np.asarray(p["fisher"], float), np.asarray(r["fisher"], float)
    return {"p_sr": rss(p["sigma_r_deg"]), "p_st": 100 * rss(p["sigma_t_m"]), "p_shr": p["shift_r_deg"],
            "p_sht": 100 * p["shift_t_m"], "k_sr": rss(r["sigma_r_deg"]), "k_st": 100 * rss(r["sigma_t_m"]),
            "k_shr": r["shift_r_deg"], "k_sht": 100 * r["shift_t_m"],
            "tr_r": np.trace(Fp[:3, :3]) / np.trace(Fr[:3, :3]), "tr_t": np.trace(Fp[3:, 3:]) / np.trace(Fr[3:, 3:]),
            "k_rms": float(np.sqrt(r["cost"] * r["sigma"] ** 2 / 2)), "k_scale": r["sigma"]}


def main(paths: list[str]) -> None:
    groups: dict = defaultdict(dict)
    for path in paths:
        doc = json.loads(open(path).read())
        if doc["config"]["robust"] != "none":
            raise SystemExit(f"{path}: robust={doc['config']['robust']}: the keypoint RMS needs robust=none")
        at = doc["at"]["gt"]
        if "secant" not in at:
            continue
        renderer = doc["method"] + ("" if doc["method"] != "nerfels" else
                                    f" renderer={doc['options'].get('renderer', 'baked')}")
        pair = f"{doc['ref']}->{doc['query']}"
        groups[(renderer, at["secant"]["fd_step"])][pair] = (figures(at["terms"]), figures(at["secant"]["terms"]))
    for (renderer, h), pairs in sorted(groups.items()):
        print(f"\n## {renderer}, secant over {1000 * h:g} mm / mrad ({len(pairs)} pairs)")
        print("| pair | photometric sigma R deg / t cm: exact -> secant | photometric shift R deg / t cm: exact -> "
              "secant | keypoints sigma | keypoints shift | trace ratio photo/keypoints R / t: exact -> secant | "
              "exact / secant photometric fisher trace R / t | keypoints at the truth's scale: residual RMS px "
              "(scale used), sigma R / t, secant trace ratio R / t |")
        print("|---|---|---|---|---|---|---|---|")
        rows = []
        for pair, (e, s) in sorted(pairs.items()):
            jr = (e["tr_r"] / s["tr_r"], e["tr_t"] / s["tr_t"])
            q = e["k_rms"] / e["k_scale"]  # the keypoints' sigmas at the truth's residual scale
            e.update(k_sr_truth=q * e["k_sr"], k_st_truth=q * e["k_st"])
            s.update(tr_r_truth=s["tr_r"] * q * q, tr_t_truth=s["tr_t"] * q * q)
            rows.append((e, s, jr))
            print(f"| {pair} | {e['p_sr']:.3f} / {e['p_st']:.3f} -> {s['p_sr']:.3f} / {s['p_st']:.3f} | "
                  f"{e['p_shr']:.3f} / {e['p_sht']:.2f} -> {s['p_shr']:.3f} / {s['p_sht']:.2f} | "
                  f"{e['k_sr']:.3f} / {e['k_st']:.3f} | {e['k_shr']:.3f} / {e['k_sht']:.2f} | "
                  f"{e['tr_r']:.3g} / {e['tr_t']:.3g} -> {s['tr_r']:.3g} / {s['tr_t']:.3g} | {jr[0]:.3g} / {jr[1]:.3g} | "
                  f"{e['k_rms']:.2f} ({e['k_scale']:.2f}), {e['k_sr_truth']:.3f} / {e['k_st_truth']:.3f}, "
                  f"{s['tr_r_truth']:.3g} / {s['tr_t_truth']:.3g} |")
        med = lambda f, i: float(np.median([r[i][f] for r in rows]))  # noqa: E731
        print(f"| **median** | {med('p_sr', 0):.3f} / {med('p_st', 0):.3f} -> {med('p_sr', 1):.3f} / "
              f"{med('p_st', 1):.3f} | {med('p_shr', 0):.3f} / {med('p_sht', 0):.2f} -> {med('p_shr', 1):.3f} / "
              f"{med('p_sht', 1):.2f} | {med('k_sr', 0):.3f} / {med('k_st', 0):.3f} | {med('k_shr', 0):.3f} / "
              f"{med('k_sht', 0):.2f} | {med('tr_r', 0):.3g} / {med('tr_t', 0):.3g} -> {med('tr_r', 1):.3g} / "
              f"{med('tr_t', 1):.3g} | {float(np.median([r[2][0] for r in rows])):.3g} / "
              f"{float(np.median([r[2][1] for r in rows])):.3g} | {med('k_rms', 0):.2f}, {med('k_sr_truth', 0):.3f} / "
              f"{med('k_st_truth', 0):.3f}, {med('tr_r_truth', 1):.3g} / {med('tr_t_truth', 1):.3g} |")
        # the keypoints' own secant, for the record: a smooth term's is its derivative
        ratio = lambda i, a, b: float(np.median([r[i][a] / r[0][b] for r in rows]))  # noqa: E731
        print(f"median over the pairs of the sigma ratio photometric / keypoints (scale used) R / t: exact "
              f"{ratio(0, 'p_sr', 'k_sr'):.3g} / {ratio(0, 'p_st', 'k_st'):.3g}, secant {ratio(1, 'p_sr', 'k_sr'):.3g}"
              f" / {ratio(1, 'p_st', 'k_st'):.3g}; keypoints at the truth's scale: exact "
              f"{ratio(0, 'p_sr', 'k_sr_truth'):.3g} / {ratio(0, 'p_st', 'k_st_truth'):.3g}, secant "
              f"{ratio(1, 'p_sr', 'k_sr_truth'):.3g} / {ratio(1, 'p_st', 'k_st_truth'):.3g}")
        dk = max(abs(r[1]["k_sr"] / r[0]["k_sr"] - 1) for r in rows)
        print(f"(keypoints: secant sigma within {100 * dk:.2g}% of the exact one on every pair)")


if __name__ == "__main__":
    main(sys.argv[1:])

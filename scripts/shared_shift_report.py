"""The part of the photometric shift at the truth that the patches share (issue 20 item 5,
docs/results.md §3.32), from ``scripts/info_scaling.py``'s per-patch figures.

    python scripts/shared_shift_report.py INFO.jsonl [--floor FLOOR.json] [--n N]

Per pair (``nerfels.solve.shared_shift``): the photometric term's first-order shift at the
truth ``d`` (rotation deg / translation cm), the share of the patches' pull energy the single
best 6-dof shift explains, and the share of ``d`` that is common to the patches (clustered
sandwich; split halves, pooled over the pairs).  With ``--floor`` (``scripts/gt_floor.py
floor --json``): the cosine between ``d``'s rotation and the ground truth's offset from the
matches' depth-free epipolar optimum (``T_epi``), and between ``d`` and PnP's offset from
the truth (rotation; translation): does the common shift point where the matches say the
truth is?
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> int:
    from nerfels.eval.gt_check import direction_agreement, error_vectors
    from nerfels.solve.shared_shift import pose_error_parts, shared_shift

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("info")
    p.add_argument("--floor", default=None)
    p.add_argument("--n", type=int, default=None, help="only the records of this patch count")
    p.add_argument("--min-patches", type=int, default=12, help="pairs with fewer patches are listed, not pooled")
    a = p.parse_args(argv)
    rows = [json.loads(x) for x in Path(a.info).read_text().splitlines() if x.strip()]
    rows = [r for r in rows if "error" not in r and r.get("patches") and (a.n is None or r["n"] == a.n)]
    floor = {}
    if a.floor:
        floor = {(r["ref"], r["query"]): r for r in json.loads(Path(a.floor).read_text())}
    print(f"{len(rows)} pairs ({Path(a.info).name}); shift d at the truth, its common share\n")
    print("| pair | patches | drift R / t | d R (deg) / t (cm) | pulls explained by one shift | common share R / t "
          "(sandwich) | common share R / t (split halves) | cos(d, gt->epipolar optimum) R | cos(d, gt->PnP) R / t |")
    print("|---|---|---|---|---|---|---|---|---|")
    acc = {k: [] for k in ("n2r", "n2t", "spr", "spt", "shr", "sht", "expl", "ce", "cpr", "cpt", "dr", "dt")}
    for r in rows:
        T = np.asarray(r["T_gt"], np.float64)
        g = np.array([q["gradient"] for q in r["patches"]], np.float64)
        H = np.array([q["hessian"] if q["hessian"] is not None else np.full((6, 6), np.nan)
                      for q in r["patches"]], np.float64)
        s = shared_shift(g, H, parts=pose_error_parts(T), draws=200)
        pr, pt = s.parts["r"], s.parts["t"]
        acc["n2r"].append(pr["norm2"]); acc["n2t"].append(pt["norm2"])  # noqa: E702
        acc["spr"].append(pr["common_norm2_split"]); acc["spt"].append(pt["common_norm2_split"])  # noqa: E702
        acc["shr"].append(pr["share_sandwich"]); acc["sht"].append(pt["share_sandwich"])  # noqa: E702
        acc["expl"].append(s.explained)
        acc["dr"].append(np.sqrt(pr["norm2"])); acc["dt"].append(np.sqrt(pt["norm2"]))  # noqa: E702
        M = pose_error_parts(T)
        dR, dT = M["r"] @ s.shift, M["t"] @ s.shift
        ce = cpr = cpt = float("nan")
        f = floor.get((r["ref"], r["query"]))
        if f is not None:
            ce = direction_agreement(dR, error_vectors(np.asarray(f["T_epi"]), T)[0])
            wp, tp = error_vectors(np.asarray(f["T_pnp"]), T)
            cpr, cpt = direction_agreement(dR, wp), direction_agreement(dT, tp)
        acc["ce"].append(ce); acc["cpr"].append(cpr); acc["cpt"].append(cpt)  # noqa: E702
        acc.setdefault("big", []).append(s.n_patches >= a.min_patches)
        print(f"| {r['ref']}->{r['query']} | {s.n_patches} | {r['drift_r_deg']:.3f} / {100 * r['drift_t_m']:.2f} | "
              f"{np.sqrt(pr['norm2']):.3f} / {np.sqrt(pt['norm2']):.2f} | {s.explained:.2f} | "
              f"{pr['share_sandwich']:.2f} / {pt['share_sandwich']:.2f} | "
              f"{pr['share_split']:.2f} / {pt['share_split']:.2f} | {ce:+.2f} | {cpr:+.2f} / {cpt:+.2f} |")
    big = np.asarray(acc.pop("big"), bool)
    A = {k: np.asarray(v, np.float64)[big] for k, v in acc.items()}
    print(f"\nmedians over the {int(big.sum())} pairs with >= {a.min_patches} patches: d {np.median(A['dr']):.3f} deg / {np.median(A['dt']):.2f} cm; pulls explained "
          f"{np.median(A['expl']):.2f}; common share (sandwich) R {np.median(A['shr']):.2f} / t {np.median(A['sht']):.2f}; "
          f"pooled split halves (sum d_A.d_B / sum |d|^2) R {A['spr'].sum() / A['n2r'].sum():.2f} / "
          f"t {A['spt'].sum() / A['n2t'].sum():.2f}; pooled sandwich (1 - sum tr S / sum |d|^2) R "
          f"{1 - np.sum((1 - A['shr']) * A['n2r']) / A['n2r'].sum():.2f} / t "
          f"{1 - np.sum((1 - A['sht']) * A['n2t']) / A['n2t'].sum():.2f}")
    if floor:
        print(f"cos(d, gt->epipolar optimum) R: median {np.nanmedian(A['ce']):+.2f}, > 0.5 on "
              f"{int(np.sum(A['ce'] > 0.5))} of {int(np.sum(np.isfinite(A['ce'])))}; cos(d, gt->PnP) R median "
              f"{np.nanmedian(A['cpr']):+.2f} ({int(np.sum(A['cpr'] > 0.5))} > 0.5), t {np.nanmedian(A['cpt']):+.2f} "
              f"({int(np.sum(A['cpt'] > 0.5))} > 0.5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

"""Is it the ground truth or the matches that is off?  Several detectors on the same pairs
(issue 20, docs/results.md §3.40).

§3.32 found the HoloLens truth contradicted by the SIFT matches depth-free (chi2 184 on 5
dof).  With one detector that cannot tell a truth error from an error the matches share
(matches on one surface with a common localisation bias, so the formal sigma, which treats
the matches as independent, is too small).  Independent detectors can: per pair each one's
depth-free epipolar optimum (``nerfels.eval.gt_check.fit_epipolar``, robust, started at the
truth, PnP's inliers) with its formal covariance, all in one chart (the rotation vector of
``R R_gt^T`` and the translation direction's tangent coordinates around the truth, the chart
``fit_epipolar`` fits in when started at the truth, so the truth is the origin), then:

- two detectors against each other: ``chi2 = (p_A - p_B)^T (C_A + C_B)^-1 (p_A - p_B)``
  (about 5 where both are the truth's image under independent noise of their formal size),
  the rotation and translation-direction angles between the optima;
- each against the truth: ``chi2 = p^T C^-1 p`` (§3.32's figure), the angles;
- the direction: the cosine of the two detectors' rotation vectors ``p_A[:3]``, ``p_B[:3]``
  (each ``optimum - truth``; high where a common offset of the truth dominates, about 0 for
  independent errors);
- the same cosine of the whitened 5-vectors (``whitened_cosine``: the plain one reads
  ``|cos|`` near 1 under independent noise where the covariance has one weak axis);
- the consensus of the detectors (``consensus``): their scatter about it gives a Birge
  ratio (how much the formal variances understate their disagreement), and the truth's
  chi2 against the consensus with the covariance inflated by it;
- a three-cornered hat per pair over the estimates (detectors and truth): the variances
  ``s_i^2`` that best explain the squared rotation distances ``|v_i - v_j|^2 = s_i^2 + s_j^2``
  (least squares; exact for independent errors, and an error the detectors share is given
  to the truth, since it cancels between detectors).

    python scripts/gt_detectors.py compare --data sift=H22-data.npz --data disk=H22-disk.npz ... [--inliers gt:3] [--json F]
        (the files are ``scripts/gt_floor.py collect`` outputs, one per detector; the pairs
        all of them solved)
    python scripts/gt_detectors.py control DATA.npz [--noise 0.5 --seeds 1 2] [--json F]
        the same comparison between independent noise draws on one match set (the demo
        room's exact ``gt`` matches, collected with ``--keypoint-noise 0``): Gaussian noise
        of ``--noise`` px on each query coordinate, one draw per seed

Test: tests/eval/test_gt_detectors.py.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

CHI2_5_95 = 11.07  # the 5-dof 95% point


@dataclass(frozen=True, eq=False)
class Optimum:
    """One detector's epipolar optimum of one pair in the truth's chart.

    p: ``[5]`` rotation vector of ``R R_gt^T`` (radians), translation-direction tangent
    coordinates; C: ``[5, 5]`` its formal covariance; T: the optimum; scale_px: the robust
    residual scale; n: matches."""

    p: np.ndarray
    C: np.ndarray
    T: np.ndarray
    scale_px: float
    n: int

    @property
    def sigma_r_deg(self) -> float:
        return math.degrees(math.sqrt(max(float(np.trace(self.C[:3, :3])), 0.0)))


def optimum(xy_ref, xy_query, K_ref, K_query, T_gt, scale_px: float = 1.0) -> Optimum:
    """``fit_epipolar`` started at ``T_gt``: its parameters and covariance in the truth's chart."""
    from nerfels.eval.gt_check import fit_epipolar, pose_params

    fit = fit_epipolar(xy_ref, xy_query, K_ref, K_query, T_gt, scale_px)
    return Optimum(p=pose_params(fit.T, T_gt, "epipolar"), C=fit.covariance, T=fit.T,
                   scale_px=fit.scale_px, n=fit.n)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def rotation_deg(Ta: np.ndarray, Tb: np.ndarray) -> float:
    from scipy.spatial.transform import Rotation

    return math.degrees(float(np.linalg.norm(Rotation.from_matrix(Ta[:3, :3] @ Tb[:3, :3].T).as_rotvec())))


def versus(a: Optimum, b: Optimum | None) -> dict:
    """``a`` against ``b`` (None: the truth, the chart's origin): chi2 of the difference with
    the summed covariances (independent errors), the angles, the formal sigma of the rotation
    distance, and the rotation distance in units of it."""
    d = a.p - (0 if b is None else b.p)
    C = a.C + (0 if b is None else b.C)
    chi2 = float(d @ np.linalg.pinv(C) @ d)
    chi2_r = float(d[:3] @ np.linalg.pinv(C[:3, :3]) @ d[:3])  # the rotation's marginal (3 dof)
    chi2_t = float(d[3:] @ np.linalg.pinv(C[3:, 3:]) @ d[3:])  # the translation direction's (2 dof)
    r = math.degrees(float(np.linalg.norm(d[:3]))) if b is None else rotation_deg(a.T, b.T)
    sig = math.degrees(math.sqrt(max(float(np.trace(C[:3, :3])), 0.0)))
    out = {"chi2": chi2, "chi2_r": chi2_r, "chi2_t": chi2_t, "r_deg": r, "sigma_r_deg": sig,
           "r_over_sigma": r / sig if sig > 0 else math.nan,
           "t_dir_deg": math.degrees(float(np.linalg.norm(d[3:])))}  # tangent coordinates: radians, to first order
    return out


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    return float(a @ b / (na * nb)) if na > 0 and nb > 0 else math.nan


def whitened_cosine(a: "Optimum", b: "Optimum") -> float:
    """The cosine of the two optima's 5-vectors (each ``optimum - truth``) whitened by their
    mean covariance ``((C_a + C_b) / 2)^-1/2``: about 0 (spread ``1/sqrt(5)``) for independent
    errors of the formal size, whatever the covariance's shape (the plain rotation-vector
    cosine is not: errors along one weak axis give ``|cos|`` near 1 with either sign)."""
    w, V = np.linalg.eigh(0.5 * (a.C + b.C))
    keep = w > w.max() * 1e-12
    W = (V[:, keep] / np.sqrt(w[keep])).T
    return cosine(W @ a.p, W @ b.p)


def hat_variances(vectors: dict[str, np.ndarray]) -> dict[str, float]:
    """A three-cornered (or N-cornered) hat: per estimate the variance ``s_i^2`` that best
    explains ``|v_i - v_j|^2 = s_i^2 + s_j^2`` over all couples (least squares; three
    estimates: the closed form ``(d_ij^2 + d_ik^2 - d_jk^2) / 2``).  May be negative (noise,
    or correlated errors between estimates)."""
    names = list(vectors)
    if len(names) < 3:
        raise ValueError(f"hat_variances: needs 3 or more estimates, got {len(names)}")
    rows, rhs = [], []
    for i, j in itertools.combinations(range(len(names)), 2):
        row = np.zeros(len(names))
        row[i] = row[j] = 1.0
        rows.append(row)
        rhs.append(float(np.sum((vectors[names[i]] - vectors[names[j]]) ** 2)))
    s2 = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
    return dict(zip(names, (float(x) for x in s2)))


def consensus(opts: list[Optimum]) -> dict:
    """The detectors' inverse-covariance-weighted mean ``p_bar`` (covariance ``(sum C_i^-1)^-1``),
    their scatter about it (``chi2_scatter = sum (p_i - p_bar)^T C_i^-1 (p_i - p_bar)`` on
    ``5 (k - 1)`` dof; ``birge`` = chi2_scatter / dof, the factor by which the formal
    variances understate the detectors' disagreement), and the truth against the consensus:
    ``chi2_gt`` with the formal covariance and ``chi2_gt_birge`` with it inflated by the
    Birge ratio (where it exceeds 1): what is left once the matches' own disagreement is
    allowed for."""
    infos = [np.linalg.pinv(o.C) for o in opts]
    C_bar = np.linalg.pinv(sum(infos))
    p_bar = C_bar @ sum(I @ o.p for I, o in zip(infos, opts))
    scatter = float(sum((o.p - p_bar) @ I @ (o.p - p_bar) for I, o in zip(infos, opts)))
    dof = 5 * (len(opts) - 1)
    birge = scatter / dof
    chi2_gt = float(p_bar @ sum(infos) @ p_bar)
    return {"p": p_bar.tolist(), "r_deg": math.degrees(float(np.linalg.norm(p_bar[:3]))),
            "sigma_r_deg": math.degrees(math.sqrt(max(float(np.trace(C_bar[:3, :3])), 0.0))),
            "chi2_scatter": scatter, "dof": dof, "birge": birge, "chi2_gt": chi2_gt,
            "chi2_gt_birge": chi2_gt / max(1.0, birge)}


def compare_pair(opt: dict[str, Optimum]) -> dict:
    """Every couple of detectors and each detector against the truth (module docstring)."""
    rec = {"n": {k: o.n for k, o in opt.items()}, "scale_px": {k: o.scale_px for k, o in opt.items()},
           "sigma_r_deg": {k: o.sigma_r_deg for k, o in opt.items()},
           "vs_gt": {k: versus(o, None) for k, o in opt.items()}, "couples": {}}
    for a, b in itertools.combinations(opt, 2):
        v = versus(opt[a], opt[b])
        v["cos_rot"] = cosine(opt[a].p[:3], opt[b].p[:3])
        v["cos_white"] = whitened_cosine(opt[a], opt[b])
        rec["couples"][f"{a}-{b}"] = v
    rec["consensus"] = consensus(list(opt.values()))
    vecs = {k: np.degrees(o.p[:3]) for k, o in opt.items()}
    vecs["gt"] = np.zeros(3)
    rec["hat_deg2"] = hat_variances(vecs)
    if len(opt) >= 3:
        rec["hat_detectors_deg2"] = hat_variances({k: np.degrees(o.p[:3]) for k, o in opt.items()})
    return rec


def _med(xs) -> float:
    xs = [x for x in xs if x is not None and np.isfinite(x)]
    return float(np.median(xs)) if xs else math.nan


def summarise(recs: list[dict], names: list[str], pnp: list[dict] | None = None) -> str:
    """The tables (markdown) of ``compare``: medians over the pairs."""
    n = len(recs)
    lines = [f"{n} pairs; matches a pair (median): " + ", ".join(f"{k} {_med([r['n'][k] for r in recs]):.0f}" for k in names), ""]
    lines.append("| couple | rotation apart (deg) | formal sigma of it (deg) | rotation / sigma | translation direction apart (deg) "
                 "| chi2 (5 dof) | its rotation / translation parts (3 / 2 dof) | pairs over the 95% point "
                 "| cos of the rotation vectors (optimum - truth) | cos whitened (5 dof) |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    for c in recs[0]["couples"]:
        V = [r["couples"][c] for r in recs]
        lines.append(f"| {c} | {_med([v['r_deg'] for v in V]):.3f} | {_med([v['sigma_r_deg'] for v in V]):.3f} "
                     f"| {_med([v['r_over_sigma'] for v in V]):.2f} | {_med([v['t_dir_deg'] for v in V]):.2f} "
                     f"| {_med([v['chi2'] for v in V]):.1f} | {_med([v['chi2_r'] for v in V]):.1f} / {_med([v['chi2_t'] for v in V]):.1f} "
                     f"| {sum(v['chi2'] > CHI2_5_95 for v in V)} of {n} "
                     f"| {_med([v['cos_rot'] for v in V]):+.2f} (mean {np.nanmean([v['cos_rot'] for v in V]):+.2f}) "
                     f"| {_med([v['cos_white'] for v in V]):+.2f} (mean {np.nanmean([v['cos_white'] for v in V]):+.2f}) |")
    for k in names:
        V = [r["vs_gt"][k] for r in recs]
        lines.append(f"| {k}-truth | {_med([v['r_deg'] for v in V]):.3f} | {_med([v['sigma_r_deg'] for v in V]):.3f} "
                     f"| {_med([v['r_over_sigma'] for v in V]):.2f} | {_med([v['t_dir_deg'] for v in V]):.2f} "
                     f"| {_med([v['chi2'] for v in V]):.1f} | {_med([v['chi2_r'] for v in V]):.1f} / {_med([v['chi2_t'] for v in V]):.1f} "
                     f"| {sum(v['chi2'] > CHI2_5_95 for v in V)} of {n} | – | – |")
    C = [r["consensus"] for r in recs]
    lines.append("")
    lines.append("| the detectors' consensus (inverse-covariance mean) | rotation from the truth (deg) | its formal sigma (deg) "
                 f"| detectors' scatter about it: chi2 ({C[0]['dof']} dof) | Birge ratio (chi2 / dof) | the truth's chi2 (5 dof) "
                 "| with the Birge ratio | pairs over the 95% point, with it |")
    lines.append("|---|---|---|---|---|---|---|---|")
    lines.append(f"| medians over {n} pairs | {_med([c['r_deg'] for c in C]):.3f} | {_med([c['sigma_r_deg'] for c in C]):.3f} "
                 f"| {_med([c['chi2_scatter'] for c in C]):.1f} | {_med([c['birge'] for c in C]):.2f} "
                 f"| {_med([c['chi2_gt'] for c in C]):.1f} | {_med([c['chi2_gt_birge'] for c in C]):.1f} "
                 f"| {sum(c['chi2_gt_birge'] > CHI2_5_95 for c in C)} of {n} |")
    lines.append("")
    hat_names = list(recs[0]["hat_deg2"])
    lines.append("| hat over | " + " | ".join(f"{k}: sqrt(median s^2) (deg)" for k in hat_names) + " |")
    lines.append("|---|" + "---|" * len(hat_names))
    lines.append("| detectors + truth | " + " | ".join(
        f"{math.sqrt(max(0.0, _med([r['hat_deg2'][k] for r in recs]))):.3f}" for k in hat_names) + " |")
    if "hat_detectors_deg2" in recs[0]:
        lines.append("| detectors only | " + " | ".join(
            f"{math.sqrt(max(0.0, _med([r['hat_detectors_deg2'][k] for r in recs]))):.3f}" if k != "gt" else "–"
            for k in hat_names) + " |")
    lines.append("| formal sigma (median) | " + " | ".join(
        f"{_med([r['sigma_r_deg'][k] for r in recs]):.3f}" if k != "gt" else "–" for k in hat_names) + " |")
    if pnp:
        lines.append("")
        lines.append("| PnP poses | " + " | ".join(pnp[0]) + " |")
        lines.append("|---|" + "---|" * len(pnp[0]))
        lines.append("| rotation (deg, median) | " + " | ".join(f"{_med([p[k] for p in pnp]):.3f}" for k in pnp[0]) + " |")
    return "\n".join(lines)


def compare(a: argparse.Namespace) -> int:
    from gt_floor import _pairs

    files = {}
    for s in a.data:
        name, _, path = s.partition("=")
        if not path:
            raise SystemExit(f"--data must be NAME=FILE.npz, got {s!r}")
        files[name] = {(d["ref"], d["query"]): d for d in _pairs(path, inliers=a.inliers)}
    names = list(files)
    if len(names) < 2:
        raise SystemExit("compare: give two or more --data NAME=FILE.npz")
    keys = [k for k in files[names[0]] if all(k in files[n] for n in names[1:])]
    recs, pnp = [], []
    for key in keys:
        ds = {n: files[n][key] for n in names}
        T_gt = ds[names[0]]["T_gt"]
        for n in names[1:]:
            if not np.allclose(ds[n]["T_gt"], T_gt, atol=1e-9):
                raise SystemExit(f"{key[0]}->{key[1]}: the files' truths differ ({names[0]} vs {n})")
        if any(len(d["xy_ref"]) < 8 for d in ds.values()):
            print(f"{key[0]}->{key[1]}: fewer than 8 inliers for one detector; left out", flush=True)
            continue
        opt = {n: optimum(d["xy_ref"], d["xy_query"], d["K_ref"], d["K_query"], T_gt) for n, d in ds.items()}
        rec = compare_pair(opt)
        rec.update(ref=key[0], query=key[1], T_opt={n: o.T.tolist() for n, o in opt.items()},
                   p_opt={n: o.p.tolist() for n, o in opt.items()})
        pr = {f"{n}-truth": rotation_deg(ds[n]["T_pnp"], T_gt) for n in names}
        pr.update({f"{x}-{y}": rotation_deg(ds[x]["T_pnp"], ds[y]["T_pnp"]) for x, y in itertools.combinations(names, 2)})
        pr.update({f"{n}: PnP-optimum": rotation_deg(ds[n]["T_pnp"], opt[n].T) for n in names})
        rec["pnp_r_deg"] = pr
        pnp.append(pr)
        recs.append(rec)
        print(f"{key[0]}->{key[1]} n=" + "/".join(str(o.n) for o in opt.values()) + ": "
              + "; ".join(f"{c} {v['r_deg']:.3f} deg chi2 {v['chi2']:.1f} cos {v['cos_rot']:+.2f}" for c, v in rec["couples"].items())
              + "; vs truth " + ", ".join(f"{k} {v['r_deg']:.3f} deg chi2 {v['chi2']:.0f}" for k, v in rec["vs_gt"].items()), flush=True)
    print(f"\npairs all of {', '.join(names)} solved: {len(keys)}\n")
    print(summarise(recs, names, pnp))
    if a.json:
        from nerfels.atomic import atomic_write

        with atomic_write(a.json, "w") as f:
            f.write(json.dumps(recs, indent=1))
    return 0


def noise_draws(d: dict, noise: float, seeds: list[int]) -> dict[str, dict]:
    """Independent draws of Gaussian noise (``noise`` px a coordinate) on one match set's query keypoints."""
    out = {}
    for s in seeds:
        rng = np.random.default_rng(s)
        e = dict(d)
        e["xy_query"] = d["xy_query"] + rng.normal(0.0, noise, d["xy_query"].shape)
        out[f"seed{s}"] = e
    return out


def control(a: argparse.Namespace) -> int:
    from gt_floor import _pairs

    recs = []
    names = [f"seed{s}" for s in a.seeds]
    for k, d in enumerate(_pairs(a.data)):
        if len(d["xy_ref"]) < 8:
            continue
        draws = noise_draws(d, a.noise, [s * 1000 + k for s in a.seeds])
        opt = {n: optimum(e["xy_ref"], e["xy_query"], e["K_ref"], e["K_query"], d["T_gt"])
               for n, e in zip(names, draws.values())}
        rec = compare_pair(opt)
        rec.update(ref=d["ref"], query=d["query"])
        recs.append(rec)
        print(f"{d['ref']}->{d['query']}: " + "; ".join(f"{c} {v['r_deg']:.3f} deg chi2 {v['chi2']:.1f}"
                                                        for c, v in rec["couples"].items()), flush=True)
    print(f"\n{a.noise} px of query noise, seeds {a.seeds}\n")
    print(summarise(recs, names))
    if a.json:
        from nerfels.atomic import atomic_write

        with atomic_write(a.json, "w") as f:
            f.write(json.dumps(recs, indent=1))
    return 0


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="gt_detectors.py", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compare")
    c.add_argument("--data", action="append", default=[], help="NAME=FILE.npz (gt_floor.py collect), two or more")
    c.add_argument("--inliers", default="pnp", help="pnp (PnP's inliers) or gt:PX (|Sampson| at the truth under PX; gt_floor.py)")
    c.add_argument("--json", default=None)
    k = sub.add_parser("control")
    k.add_argument("data")
    k.add_argument("--noise", type=float, default=0.5)
    k.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    k.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.cmd == "control" and len(a.seeds) < 2:
        raise SystemExit("control: give two or more --seeds")
    return {"compare": compare, "control": control}[a.cmd](a)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

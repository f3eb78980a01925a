"""Is the photometric term biased or just weak?  ``nerfels diagnose`` over many pairs and patch counts (issue 20).

usage: python scripts/info_scaling.py DATASET PAIRS.csv OUT.jsonl --method M [--n 6,12,24,48] [--grid 16x12]
           [--match-cache DIR] [--model MODEL.pt] [--inversion-cache DIR] [--option K=V ...] [--max-pairs N]
       python scripts/info_scaling.py --report OUT.jsonl [OUT2.jsonl ...]
       python scripts/info_scaling.py --subsets OUT.jsonl [OUT2.jsonl ...]   (random subsets of each pair's patches)

For each pair and patch count N: ``nerfels diagnose`` (one process, ``--start gt
--option preset=noise --option reprojection=false --option n_select=N --option
grid=G``, slices of 3 poses) solves the photometric term alone from the truth (its final
error: the drift) and measures both terms at the truth (``nerfels.solve.information``):
the photometric and reprojection terms' implied standard deviations, the photometric
term's first-order shift (its bias to first order), and PnP's error.  One JSON line per
(pair, N); a line already in OUT.jsonl is not redone.

The report: per (method, N) the medians over the pairs of the drift, the photometric
shift at the truth, the implied sigmas (the norm over the three axes, sqrt(trace), so
that an unbiased term's drift would be about this size), the ratio of the photometric
sigma to the reprojection sigma, the drift over the photometric sigma ("z": about 1 for
an unbiased term whose noise model is right, >> 1 for a biased one), and the same z of
the reprojection term (PnP's error over its sigma).  The slope of log sigma and log drift
against log N says how each scales: -1/2 for independent information, 0 for a bias.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
import sys
from pathlib import Path


def _norm(v) -> float:
    if v is None or any(x is None for x in v):
        return math.inf
    return math.sqrt(sum(x * x for x in v))


def _one(dataset: str, ref: str, query: str, method: str, n: int, a: argparse.Namespace) -> dict:
    from nerfels.cli import diagnose as diag
    from nerfels.jsonio import jsonable

    p = argparse.ArgumentParser()
    diag.add_arguments(p)
    argv = [dataset, "--ref", ref, "--query", query, "--method", method, "--start", "gt", "--slice-n", "3",
            "--option", "preset=noise", "--option", "reprojection=false", "--option", f"n_select={n}",
            "--option", f"grid={a.grid}", "--out", "unused"]
    for o in a.option:
        argv += ["--option", o]
    if a.match_cache:
        argv += ["--match-cache", a.match_cache]
    if a.model:
        argv += ["--model", a.model]
    if a.inversion_cache:
        argv += ["--inversion-cache", a.inversion_cache]
    doc, _ = diag.diagnose(p.parse_args(argv))
    doc = jsonable(doc)
    gt = doc["at"]["gt"]["terms"]
    pho, rep = gt["photometric"], gt["reprojection"]
    return {"ref": ref, "query": query, "method": method, "n": n, "options": a.option,
            "drift_r_deg": doc["errors"]["final"]["r_err_deg"], "drift_t_m": doc["errors"]["final"]["t_err_m"],
            "pnp_r_deg": doc["errors"]["pnp"]["r_err_deg"], "pnp_t_m": doc["errors"]["pnp"]["t_err_m"],
            "pho_shift_r_deg": pho["shift_r_deg"], "pho_shift_t_m": pho["shift_t_m"],
            "rep_shift_r_deg": rep["shift_r_deg"], "rep_shift_t_m": rep["shift_t_m"],
            "pho_sigma_r_deg": pho["sigma_r_deg"], "pho_sigma_t_m": pho["sigma_t_m"],
            "rep_sigma_r_deg": rep["sigma_r_deg"], "rep_sigma_t_m": rep["sigma_t_m"],
            "pho_samples": pho["n"], "ratio": doc["ratio"]["gt"], "n_patches": len(doc["at"]["gt"]["patches"]),
            "T_gt": doc["T_query_ref"]["gt"], "rep_fisher": rep["fisher"],
            # each patch's own figures at the truth: the photometric term over any subset of
            # the patches is their sum (the blocks' common weight cancels in -H^+ g)
            "patches": [{k: q[k] for k in ("gradient", "hessian", "fisher")} for q in doc["at"]["gt"]["patches"]]}


def run(a: argparse.Namespace) -> int:
    from nerfels.numerics import set_threads

    set_threads(1, "--threads")
    out = Path(a.out)
    done = set()
    if out.exists():
        for line in out.read_text().splitlines():
            r = json.loads(line)
            done.add((r["ref"], r["query"], r["n"]))
    with open(a.pairs) as f:
        pairs = [(r["ref"], r["query"]) for r in csv.DictReader(f)][: a.max_pairs]
    for n in [int(x) for x in a.n.split(",")]:
        for ref, query in pairs:
            if (ref, query, n) in done:
                continue
            try:
                rec = _one(a.dataset, ref, query, a.method, n, a)
            except Exception as e:  # a pair the method cannot solve is reported, not fatal
                rec = {"ref": ref, "query": query, "method": a.method, "n": n, "error": f"{type(e).__name__}: {e}"}
            with open(out, "a") as f:
                f.write(json.dumps(rec) + "\n")
            print(f"{a.method} n={n} {ref}->{query}: " + (rec.get("error") or
                  f"drift {rec['drift_r_deg']:.3f} deg / {100 * rec['drift_t_m']:.2f} cm"), flush=True)
    return 0


def report(files: list[str]) -> int:
    med = statistics.median
    rows = [json.loads(line) for f in files for line in Path(f).read_text().splitlines()]
    rows = [r for r in rows if "error" not in r]
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["method"], " ".join(r.get("options") or [])), []).append(r)
    print("| method | N patches | pairs | drift R (deg) / t (cm) | photometric shift at the truth R / t |"
          " photometric sigma R (deg) / t (cm) | reprojection sigma R / t | sigma ratio pho/rep R / t |"
          " z = drift / pho sigma R / t | z of PnP = PnP error / rep sigma R / t | PnP error R / t |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    fits = []
    for (method, opts), rs in sorted(groups.items()):
        byn: dict[int, list[dict]] = {}
        for r in rs:
            byn.setdefault(r["n"], []).append(r)
        # the pairs every N finished, so the rows compare
        common = set.intersection(*({(r["ref"], r["query"]) for r in v} for v in byn.values()))
        logs = []
        for n in sorted(byn):
            v = [r for r in byn[n] if (r["ref"], r["query"]) in common]
            if not v:
                continue
            f = {
                "dr": med(r["drift_r_deg"] for r in v), "dt": med(100 * r["drift_t_m"] for r in v),
                "hr": med(r["pho_shift_r_deg"] for r in v), "ht": med(100 * r["pho_shift_t_m"] for r in v),
                "sr": med(_norm(r["pho_sigma_r_deg"]) for r in v), "st": med(100 * _norm(r["pho_sigma_t_m"]) for r in v),
                "qr": med(_norm(r["rep_sigma_r_deg"]) for r in v), "qt": med(100 * _norm(r["rep_sigma_t_m"]) for r in v),
                "rr": med(_norm(r["pho_sigma_r_deg"]) / _norm(r["rep_sigma_r_deg"]) for r in v),
                "rt": med(_norm(r["pho_sigma_t_m"]) / _norm(r["rep_sigma_t_m"]) for r in v),
                "zr": med(r["drift_r_deg"] / _norm(r["pho_sigma_r_deg"]) for r in v),
                "zt": med(r["drift_t_m"] / _norm(r["pho_sigma_t_m"]) for r in v),
                "pzr": med(r["pnp_r_deg"] / _norm(r["rep_sigma_r_deg"]) for r in v),
                "pzt": med(r["pnp_t_m"] / _norm(r["rep_sigma_t_m"]) for r in v),
                "pr": med(r["pnp_r_deg"] for r in v), "pt": med(100 * r["pnp_t_m"] for r in v),
            }
            logs.append((n, f))
            label = method + (f" ({opts})" if opts else "")
            print(f"| {label} | {n} | {len(v)} | {f['dr']:.3f} / {f['dt']:.2f} | {f['hr']:.3f} / {f['ht']:.2f} |"
                  f" {f['sr']:.4f} / {f['st']:.3f} | {f['qr']:.4f} / {f['qt']:.3f} | {f['rr']:.2f} / {f['rt']:.2f} |"
                  f" {f['zr']:.1f} / {f['zt']:.1f} | {f['pzr']:.1f} / {f['pzt']:.1f} | {f['pr']:.3f} / {f['pt']:.2f} |")
        if len(logs) >= 2:
            def slope(key):
                xs = [math.log(n) for n, _ in logs]
                ys = [math.log(f[key]) for _, f in logs]
                mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
                return sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
            fits.append((method + (f" ({opts})" if opts else ""), {k: slope(k) for k in ("dr", "dt", "sr", "st")}))
    if fits:
        print("\nslope of log(median) against log(N): drift R / t, photometric sigma R / t")
        for label, s in fits:
            print(f"- {label}: drift {s['dr']:+.2f} / {s['dt']:+.2f}; sigma {s['sr']:+.2f} / {s['st']:+.2f}")
    return 0


def subsets(files: list[str], counts=(6, 12, 24, 48), draws: int = 200) -> int:
    """From each pair's per-patch figures (a run with the largest N): the photometric term
    over random subsets of N of its patches (``draws`` seeded subsets a pair), its
    first-order shift from the truth and implied sigma, against the reprojection term's."""
    import numpy as np

    from nerfels.solve.information import pseudo_inverse

    rng = np.random.default_rng(0)
    rows = [json.loads(line) for f in files for line in Path(f).read_text().splitlines()]
    rows = [r for r in rows if "error" not in r and r.get("patches")]
    med = statistics.median

    def size(T, shift):  # rotation (deg) and translation (m) of the left twist shift at T (first order)
        w, v = shift[:3], shift[3:]
        return math.degrees(float(np.linalg.norm(w))), float(np.linalg.norm(np.cross(w, T[:3, 3]) + v))

    def sigmas(T, F):  # sqrt(trace) of the implied rotation (deg) and translation (m) covariances
        cov, null, _ = pseudo_inverse(F)
        if null.shape[1]:
            return math.inf, math.inf
        t = T[:3, 3]
        Ft = np.concatenate([-np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]), np.eye(3)], 1)
        return math.degrees(math.sqrt(np.trace(cov[:3, :3]))), math.sqrt(np.trace(Ft @ cov @ Ft.T))

    by_method: dict[str, list[dict]] = {}
    for r in rows:
        by_method.setdefault(r["method"], []).append(r)
    print("| method | N patches (random subsets of each pair's patches; at most all of them) | pairs | photometric shift at the truth R (deg) / t (cm) |"
          " photometric sigma R / t | reprojection sigma R / t | sigma ratio pho / rep R / t | shift / pho sigma R / t |"
          " PnP error R / t | PnP error / rep sigma R / t |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for method, rs in sorted(by_method.items()):
        rng = np.random.default_rng(0)  # each method's draws reproducible alone
        for n in counts:
            per = []
            for r in rs:
                T = np.asarray(r["T_gt"], float)
                ok = [q for q in r["patches"] if np.isfinite(np.asarray(q["hessian"], float)).all()
                      and np.isfinite(np.asarray(q["gradient"], float)).all()]
                if len(ok) < 12:  # the same pairs in every row: those with at least 12 patches
                    continue
                m = min(n, len(ok))  # a count above the pair's patches: all of them
                G = np.array([q["gradient"] for q in ok], float)
                Hs = np.array([q["hessian"] for q in ok], float)
                Fs = np.array([q["fisher"] for q in ok], float)
                rep_r, rep_t = sigmas(T, np.asarray(r["rep_fisher"], float))
                vals = []
                for _ in range(draws if m < len(ok) else 1):
                    idx = rng.choice(len(ok), size=m, replace=False)
                    Hp, _, _ = pseudo_inverse(Hs[idx].sum(0))
                    hr, ht = size(T, -Hp @ G[idx].sum(0))
                    sr, st = sigmas(T, Fs[idx].sum(0))
                    vals.append((hr, ht, sr, st))
                v = np.median(np.array(vals), 0)
                per.append((*v, rep_r, rep_t, r["pnp_r_deg"], r["pnp_t_m"]))
            if not per:
                continue
            a = np.array(per)
            print(f"| {method} | {n} | {len(a)} | {med(a[:, 0]):.3f} / {100 * med(a[:, 1]):.2f} |"
                  f" {med(a[:, 2]):.4f} / {100 * med(a[:, 3]):.3f} | {med(a[:, 4]):.4f} / {100 * med(a[:, 5]):.3f} |"
                  f" {med(a[:, 2] / a[:, 4]):.2f} / {med(a[:, 3] / a[:, 5]):.2f} |"
                  f" {med(a[:, 0] / a[:, 2]):.1f} / {med(a[:, 1] / a[:, 3]):.1f} |"
                  f" {med(a[:, 6]):.3f} / {100 * med(a[:, 7]):.2f} | {med(a[:, 6] / a[:, 4]):.1f} / {med(a[:, 7] / a[:, 5]):.1f} |")
        # per pair: how the shift and the sigma scale from 6 patches to all of the pair's
        # (an unbiased term with independent patches: both about N^-1/2; a common bias: the
        # shift stays while the sigma shrinks)
        ex = []
        for r in rs:
            T = np.asarray(r["T_gt"], float)
            ok = [q for q in r["patches"] if np.isfinite(np.asarray(q["hessian"], float)).all()
                  and np.isfinite(np.asarray(q["gradient"], float)).all()]
            if len(ok) < 12:
                continue
            G = np.array([q["gradient"] for q in ok], float)
            Hs = np.array([q["hessian"] for q in ok], float)
            Fs = np.array([q["fisher"] for q in ok], float)
            six = []
            for _ in range(draws):
                idx = rng.choice(len(ok), size=6, replace=False)
                Hp, _, _ = pseudo_inverse(Hs[idx].sum(0))
                six.append((*size(T, -Hp @ G[idx].sum(0)), *sigmas(T, Fs[idx].sum(0))))
            six = np.median(np.array(six), 0)
            Hp, _, _ = pseudo_inverse(Hs.sum(0))
            full = np.array([*size(T, -Hp @ G.sum(0)), *sigmas(T, Fs.sum(0))])
            ex.append(np.log(full / six) / math.log(len(ok) / 6))
        if ex:
            e = np.median(np.array(ex), 0)
            print(f"\n{method}: {len(ex)} pairs with >= 12 patches; median exponent of N from 6 patches to all of a "
                  f"pair's: shift R {e[0]:+.2f} / t {e[1]:+.2f}, sigma R {e[2]:+.2f} / t {e[3]:+.2f}\n")
    return 0


def main(argv: list[str]) -> int:
    if argv[:1] == ["--report"]:
        return report(argv[1:])
    if argv[:1] == ["--subsets"]:
        return subsets(argv[1:])
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dataset")
    p.add_argument("pairs")
    p.add_argument("out")
    p.add_argument("--method", required=True)
    p.add_argument("--n", default="6,12,24,48")
    p.add_argument("--grid", default="16x12")
    p.add_argument("--match-cache", default=None)
    p.add_argument("--model", default=None)
    p.add_argument("--inversion-cache", default=None)
    p.add_argument("--option", action="append", default=[])
    p.add_argument("--max-pairs", type=int, default=None)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

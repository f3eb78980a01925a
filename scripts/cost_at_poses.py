"""cost_at_poses.py: which photometric minimum is lower?  The objective a solve minimised,
evaluated at the truth, at PnP and at several runs' end poses (docs/results.md §3.69).

For each pair solved by every run given, for each ``--anchor`` (the start a solve's
objective belongs to: ``gt`` or ``pnp``, as ``nerfels eval --start``; the patch models fix
their query pixels there and the noise model its first scale), the objective of the
method with the given options (``nerfels.eval.pose_costs``) is evaluated at the truth
(projected onto SE(3), as ``--start gt`` does), PnP's pose and every ``--run``'s end,
under each colour scale: ``start`` (the scale estimated at the anchor) and ``end:NAME``
(the Student-t scale run NAME's solve ended with, ``extras.refine.sigma_photo``), and
profiled (the Student-t score with each pose's own maximum-likelihood scale).

    python scripts/cost_at_poses.py ../shared/data/hololens-000 --pairs P.csv --method simulated \\
        --option n_select=24 --option preset=noise --option reprojection=false \\
        --option brightness=patch --option robust_photo=student-t \\
        --run gt=RUN_FROM_TRUTH --run pnp=RUN_FROM_PNP --anchor gt --anchor pnp \\
        --match-cache /work/cache/hololens-000-sift --out costs.json
    python scripts/cost_at_poses.py --report costs.json [--a gt --b pnp]   # the tables again

The report: per objective (anchor, scale), on how many pairs the end of run ``--a`` has a
lower cost than the end of run ``--b`` (exact sign test), the median relative difference,
and the same for the truth against PnP and each run's end against its own start.  A check:
at each run's own anchor and end scale, the cost at its end is its recorded final cost
(``extras.loss_final.total``; the last step may have reused a trial evaluated at the scale
before the final update, so it agrees to about that update's size).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics as st
import sys
from pathlib import Path

import numpy as np

SCALE_NOTE = {"start": "scale at the anchor", "profiled": "each pose's own scale (profiled)"}


def load_run(path: str) -> dict:
    d = Path(path)
    r = json.loads((d / "results.json" if d.is_dir() else d).read_text())
    return {(p["ref"], p["query"]): p for p in r["pairs"] if p["status"] == "ok"}


def parse_named(values: list[str], what: str) -> dict[str, str]:
    out = {}
    for v in values:
        name, sep, path = v.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"{what} must be NAME=PATH, got {v!r}")
        out[name] = path
    return out


def pair_keys(pairs_csv: str) -> list[tuple[str, str]]:
    from nerfels.data.pairs import read_pairs_csv

    return [(str(p.ref), str(p.query)) for p in read_pairs_csv(pairs_csv)]


def evaluate(args) -> dict:
    import torch

    from nerfels.data.readers import open_sequence
    from nerfels.eval.pose_costs import StartObjective, costs_at
    from nerfels.geometry.numpy_ops import nearest_rigid, pose_errors_np, relative_pose
    from nerfels.methods import MethodContext
    from nerfels.numerics import set_threads

    set_threads(args.threads, "--threads")
    runs = {k: load_run(v) for k, v in parse_named(args.run, "--run").items()}
    pnp = load_run(args.pnp) if args.pnp else None
    seq = open_sequence(args.dataset)
    ctx = MethodContext(features=args.features, model_path=Path(args.model) if args.model else None,
                        seed=args.seed, keypoint_noise_px=args.keypoint_noise_px,
                        options=dict(o.split("=", 1) for o in args.option))
    if args.inversion_cache is not None:  # one memo for both objectives: a pair's bake is made once
        from nerfels.eval.inversion_cache import InversionCache
        from nerfels.methods.memo import InversionMemo

        ctx = dataclasses.replace(ctx, inversion_memo=InversionMemo(store=InversionCache(args.inversion_cache)))
    objectives = {a: StartObjective(seq, args.method, ctx, a, match_cache=args.match_cache) for a in args.anchor}
    keys = [k for k in pair_keys(args.pairs) if all(k in r for r in runs.values()) and (pnp is None or k in pnp)]
    keys = keys[::args.every]
    out = {"dataset": args.dataset, "method": args.method, "options": ctx.options, "anchors": args.anchor,
           "runs": dict(parse_named(args.run, "--run")), "pnp": args.pnp, "pairs": []}
    for i, (ref, query) in enumerate(keys):
        T_gt = nearest_rigid(relative_pose(seq[ref].T_world_cam, seq[query].T_world_cam))
        rec = {"ref": ref, "query": query, "anchors": {}}
        for a, obj in objectives.items():
            problem, stage = obj.problem(ref, query)
            poses = {"truth": T_gt, "pnp": np.asarray(stage.pnp_pose, np.float64)}
            if pnp is not None:  # the PnP run's pose is the one the stage solved (same matches, same seed)
                rec["pnp_pose_diff"] = float(np.abs(np.asarray(pnp[(ref, query)]["T_query_ref"]) - poses["pnp"]).max())
            poses.update({f"end:{n}": np.asarray(r[(ref, query)]["T_query_ref"], np.float64) for n, r in runs.items()})
            # each refined run's end scale (a run of poses alone, e.g. PnP's or a reference's, has none)
            sigmas = {"start": None, **{f"end:{n}": float(r[(ref, query)]["extras"]["refine"]["sigma_photo"])
                                        for n, r in runs.items() if _refined(r[(ref, query)])}}
            own_start = {"gt": "truth", "pnp": "pnp"}[a]
            for name in args.restart if a in runs else ():  # this objective solved again from another pose
                if name in (own_start, f"end:{a}"):  # its own start and end: nothing to learn
                    continue
                iters = int(runs[a][(ref, query)]["extras"]["joint_config"]["iters"])
                res = obj.solve_from(poses[name], iters)
                poses[f"restart:{name}"] = np.asarray(res.T_query_ref, np.float64)
                rec.setdefault("restart", {}).setdefault(a, {})[name] = {
                    "iterations": res.iterations, "converged": res.info.get("converged", ""),
                    "sigma_photo": res.info.get("sigma_photo"), "loss_final": res.loss_final["total"]}
                sigmas[f"end:restart:{name}"] = float(res.info["sigma_photo"])
            rec.setdefault("errors", {})[a] = {k: dict(zip(("t_err_m", "r_err_deg"), pose_errors_np(T, T_gt)))
                                               for k, T in poses.items()}
            with torch.no_grad():
                rec["anchors"][a] = costs_at(problem, poses, sigmas)
        # each run's recorded final cost, beside this evaluation at its own anchor and end scale
        rec["recorded"] = {n: float(r[(ref, query)]["extras"]["refine"]["loss_final"]["total"])
                           for n, r in runs.items() if _refined(r[(ref, query)])}
        out["pairs"].append(rec)
        print(f"{i + 1}/{len(keys)} {ref}-{query}", file=sys.stderr, flush=True)
    return out


def _refined(pair: dict) -> bool:
    """Whether a run's pair record comes from a refinement (holds its end's colour scale)."""
    return "sigma_photo" in pair.get("extras", {}).get("refine", {})


def sign_p(lower: int, higher: int) -> float:
    from nerfels.eval.paired import sign_test

    return sign_test([-1.0] * lower + [1.0] * higher).p


def compare(doc: dict, a: str, b: str) -> list[dict]:
    """Per objective (anchor x scale), pose ``a`` against pose ``b``: pairs where ``a``'s cost
    is lower, higher, the sign test and the median relative difference ``(a - b) / |b|``
    (profiled: the difference of the per-sample scores)."""
    rows = []
    anchors = doc["anchors"]
    for anc in anchors:
        a_, b_ = a.replace("{anchor}", anc), b.replace("{anchor}", anc)
        if not all(a_ in p["anchors"][anc]["profiled"] and b_ in p["anchors"][anc]["profiled"] for p in doc["pairs"]):
            continue
        scales = [s for s in doc["pairs"][0]["anchors"][anc]["cost"]
                  if all(s in p["anchors"][anc]["cost"] for p in doc["pairs"])] + ["profiled"]
        for s in scales:
            d = []
            for p in doc["pairs"]:
                c = p["anchors"][anc]
                if s == "profiled":
                    va, vb = c["profiled"][a_], c["profiled"][b_]
                    d.append(va - vb)
                else:
                    va, vb = c["cost"][s][a_], c["cost"][s][b_]
                    d.append((va - vb) / abs(vb))
            lower, higher = sum(x < 0 for x in d), sum(x > 0 for x in d)
            rows.append({"anchor": anc, "scale": s, "n": len(d), "lower": lower, "higher": higher,
                         "p": sign_p(lower, higher), "median": st.median(d)})
    return rows


def recorded_check(doc: dict) -> dict[str, dict]:
    """Per run: the median and largest relative gap between its recorded final cost and
    this evaluation at its own anchor (the run name when it is an anchor) and end scale."""
    out = {}
    for n in doc["runs"]:
        if n not in doc["anchors"]:
            continue
        gaps = [abs(p["anchors"][n]["cost"][f"end:{n}"][f"end:{n}"] - p["recorded"][n]) / abs(p["recorded"][n])
                for p in doc["pairs"]]
        out[n] = {"median": st.median(gaps), "max": max(gaps), "n": len(gaps)}
    return out


def restart_report(doc: dict) -> list[str]:
    """Each objective solved again from other poses (``--restart``): its cost there against
    the objective's own end, and where it lands (errors against the truth)."""
    from nerfels.eval.paired import sign_test

    starts = sorted({n for p in doc["pairs"] for r in p.get("restart", {}).values() for n in r})
    lines = []
    for name in starts:
        lines += [f"**restart from `{name}`: each objective solved from there, against that objective's own end**", "",
                  "| objective (anchor) | scale | pairs | restart lower | restart higher | sign p | median (restart - own) / own |",
                  "|---|---|---|---|---|---|---|"]
        for r in compare(doc, f"restart:{name}", "end:{anchor}"):
            med = f"{r['median']:+.3g}" + (" (score)" if r["scale"] == "profiled" else "")
            lines.append(f"| {r['anchor']} | {r['scale']} | {r['n']} | {r['lower']} | {r['higher']} | {r['p']:.2g} | {med} |")
        lines += ["", "| objective (anchor) | pairs | its own end R / t (median) | the restart's end R / t | restart nearer "
                  "the truth R / t (sign p) | restarts at the cap |", "|---|---|---|---|---|---|"]
        best = ["", "| objective (anchor) | pairs | the restart's end the lower | the lower end's R / t | against PnP's "
                "error R / t |", "|---|---|---|---|---|"]
        for anc in doc["anchors"]:
            ps = [p for p in doc["pairs"] if name in p.get("restart", {}).get(anc, {})]
            if not ps:
                continue
            own = [p["errors"][anc][f"end:{anc}"] for p in ps]
            rs = [p["errors"][anc][f"restart:{name}"] for p in ps]
            sr = sign_test([b["r_err_deg"] - a["r_err_deg"] for a, b in zip(own, rs)])
            stt = sign_test([b["t_err_m"] - a["t_err_m"] for a, b in zip(own, rs)])
            cap = sum(not p["restart"][anc][name]["converged"] for p in ps)
            # the two starts' lower-cost end (at the scale the objective's own run ended with): a 2-start search
            pick = [p["errors"][anc][f"restart:{name}"]
                    if p["anchors"][anc]["cost"][f"end:{anc}"][f"restart:{name}"]
                    < p["anchors"][anc]["cost"][f"end:{anc}"][f"end:{anc}"] else p["errors"][anc][f"end:{anc}"]
                    for p in ps]
            base = [p["errors"][anc]["pnp"] for p in ps]
            picked = sum(a is not b for a, b in zip(pick, own))
            best.append(f"| {anc} | {len(ps)} | {picked} | {st.median(x['r_err_deg'] for x in pick):.3f} / "
                        f"{100 * st.median(x['t_err_m'] for x in pick):.2f} | "
                        f"{st.median(x['r_err_deg'] for x in pick) / st.median(x['r_err_deg'] for x in base):.2f}x / "
                        f"{st.median(x['t_err_m'] for x in pick) / st.median(x['t_err_m'] for x in base):.2f}x |")
            lines.append(f"| {anc} | {len(ps)} | {st.median(x['r_err_deg'] for x in own):.3f} / "
                         f"{100 * st.median(x['t_err_m'] for x in own):.2f} | "
                         f"{st.median(x['r_err_deg'] for x in rs):.3f} / {100 * st.median(x['t_err_m'] for x in rs):.2f} | "
                         f"{sr.nearer} ({sr.p:.2g}) / {stt.nearer} ({stt.p:.2g}) | {cap} |")
        lines += best + [""]
    return lines


def report(doc: dict, a: str, b: str) -> str:
    lines = [f"{len(doc['pairs'])} pairs; method {doc['method']}; anchors {', '.join(doc['anchors'])}", ""]
    for first, second, title in ((f"end:{a}", f"end:{b}", f"end of `{a}` against end of `{b}`"),
                                 ("truth", "pnp", "the truth against PnP"),
                                 (f"end:{a}", "truth", f"end of `{a}` against the truth"),
                                 (f"end:{b}", "pnp", f"end of `{b}` against PnP")):
        lines += [f"**{title}** (lower = the first has the lower cost)", "",
                  "| objective (anchor) | scale | pairs | first lower | first higher | sign p | median (first - second) / second |",
                  "|---|---|---|---|---|---|---|"]
        for r in compare(doc, first, second):
            med = f"{r['median']:+.3g}" + (" (score)" if r["scale"] == "profiled" else "")
            lines.append(f"| {r['anchor']} | {r['scale']} | {r['n']} | {r['lower']} | {r['higher']} | {r['p']:.2g} | {med} |")
        lines.append("")
    if any("restart" in p for p in doc["pairs"]):
        lines += restart_report(doc)
    chk = recorded_check(doc)
    if chk:
        lines.append("check, each run's recorded final cost against this evaluation (own anchor, own end scale): " +
                     "; ".join(f"{n}: median {v['median']:.1e}, max {v['max']:.1e} (relative, {v['n']} pairs)"
                               for n, v in chk.items()))
    diffs = [p["pnp_pose_diff"] for p in doc["pairs"] if "pnp_pose_diff" in p]
    if diffs:
        lines.append(f"PnP's pose rebuilt against the PnP run's: largest entry difference {max(diffs):.1e}")
    return "\n".join(lines)


def summary(docs: dict[str, dict]) -> str:
    """The compact table of docs/results.md §3.69: per document (label -> JSON) and objective,
    at the scale that objective's own run ended with, the four comparisons of :func:`report`;
    the spread of each count over the scales is given after the table."""
    lines = ["| run set | objective (start) | from-truth end lower than from-PnP end | truth lower than PnP | "
             "from-truth end below the truth | from-PnP end below PnP |", "|---|---|---|---|---|---|"]
    spread = 0
    for label, d in docs.items():
        for anc in d["anchors"]:
            cells = []
            for a, b in (("end:gt", "end:pnp"), ("truth", "pnp"), ("end:gt", "truth"), ("end:pnp", "pnp")):
                rows = [r for r in compare(d, a, b) if r["anchor"] == anc]
                own = [r for r in rows if r["scale"] == f"end:{anc}"][0]
                spread = max(spread, max(r["lower"] for r in rows) - min(r["lower"] for r in rows))
                cells.append(f"{own['lower']} of {own['n']} ({own['p']:.2g}), {100 * own['median']:+.1f}%")
            lines.append(f"| {label} | {'the truth' if anc == 'gt' else 'PnP'} | " + " | ".join(cells) + " |")
    return "\n".join(lines + ["", f"largest spread of a count over the scales (start, each run's end, profiled): {spread}"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--pairs")
    ap.add_argument("--method", default="nerfels")
    ap.add_argument("--model")
    ap.add_argument("--features", default="sift")
    ap.add_argument("--option", action="append", default=[])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keypoint-noise-px", type=float, default=0.0,
                    help="--features gt: the runs' keypoint noise (as nerfels eval's; default 0)")
    ap.add_argument("--run", action="append", default=[], help="NAME=RUN_DIR (results.json), repeatable")
    ap.add_argument("--pnp", help="the PnP run (its pairs and poses, checked against the rebuilt PnP)")
    ap.add_argument("--anchor", action="append", choices=("gt", "pnp"), help="objective(s): the start (repeatable)")
    ap.add_argument("--restart", action="append", default=[], metavar="POSE",
                    help="also solve each anchor's objective (its run's iterations) from POSE: truth, pnp or "
                         "end:NAME (repeatable; an anchor's own start is skipped)")
    ap.add_argument("--every", type=int, default=1, help="every k-th pair (default all)")
    ap.add_argument("--match-cache")
    ap.add_argument("--inversion-cache")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", help="write the JSON here (and FILE.md: the report)")
    ap.add_argument("--report", help="print the report of a JSON written before")
    ap.add_argument("--a", default="gt", help="run compared first (default gt)")
    ap.add_argument("--b", default="pnp", help="run compared second (default pnp)")
    ap.add_argument("--summary", action="append", default=[], metavar="LABEL=FILE",
                    help="print the compact table over JSONs written before (repeatable)")
    args = ap.parse_args(argv)
    if args.summary:
        print(summary({k: json.loads(Path(v).read_text()) for k, v in parse_named(args.summary, "--summary").items()}))
        return 0
    if args.report:
        doc = json.loads(Path(args.report).read_text())
    else:
        if not (args.dataset and args.pairs and args.run and args.anchor and args.out):
            ap.error("give DATASET, --pairs, --run, --anchor and --out (or --report FILE)")
        if args.every < 1:
            ap.error("--every must be >= 1")
        doc = evaluate(args)
        from nerfels.jsonio import jsonable

        Path(args.out).write_text(json.dumps(jsonable(doc)))
    text = report(doc, args.a, args.b)
    if args.out and not args.report:
        Path(args.out).with_suffix(".md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

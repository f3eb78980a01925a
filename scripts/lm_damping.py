"""Issue 21 item 3: how LM's steps fare on real pairs, one configuration beside another.

For each pair the matches, PnP and (for ``nerfels``) the inverted and baked Nerfels are
computed once (``PnPMemo``, ``InversionMemo``; the shared match and inversion caches when
given), then each configuration refines from the same PnP pose.  Per pair and
configuration: CPU seconds of the whole ``estimate`` (with the memos: the refinement),
LM iterations, accepted steps, the reason it stopped, the final cost of its own objective
relative to the start, and the pose errors against the truth.

    python scripts/lm_damping.py DATASET PAIRS.csv --method nerfels --model M.pt \
        --features sift --match-cache DIR [--inversion-cache DIR] [--max-pairs N] \
        --config "noise:preset=noise" --config "fast:preset=noise,lm_damping=1e-4" [--json OUT]

A configuration is ``NAME:key=value,key=value`` (``--option`` syntax of ``eval``);
options shared by all configurations go in ``--option``.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from nerfels.numerics import set_threads

set_threads(1)
from nerfels.data import open_sequence  # noqa: E402
from nerfels.data.pairs import pair_seed, read_pairs_csv  # noqa: E402
from nerfels.eval.inversion_cache import InversionCache  # noqa: E402
from nerfels.eval.match_cache import MatchCache  # noqa: E402
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose  # noqa: E402
from nerfels.methods import MethodContext, get_method  # noqa: E402
from nerfels.methods.memo import InversionMemo, PnPMemo  # noqa: E402
from nerfels.numerics import seed_global_rngs  # noqa: E402


class Steps:
    """Observer: the refine stage's LM history (accepted flags, damping, total cost)."""

    def __init__(self):
        self.rows = []

    def on_event(self, ev):
        if type(ev).__name__ == "StepState" and ev.stage == "refine":
            self.rows.append((ev.step, float(ev.losses["total"]), ev.damping, ev.accepted))


def parse_kv(text: str) -> dict:
    out = {}
    for item in filter(None, text.split(",")):
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("pairs")
    ap.add_argument("--method", default="nerfels")
    ap.add_argument("--model")
    ap.add_argument("--features", default="sift")
    ap.add_argument("--match-cache")
    ap.add_argument("--inversion-cache")
    ap.add_argument("--max-pairs", type=int, default=0)
    ap.add_argument("--skip", type=int, default=0)
    ap.add_argument("--option", action="append", default=[])
    ap.add_argument("--config", action="append", default=[])
    ap.add_argument("--json")
    a = ap.parse_args()
    seq = open_sequence(a.dataset)
    pairs = read_pairs_csv(a.pairs)[a.skip:]
    if a.max_pairs:
        pairs = pairs[:a.max_pairs]
    common = {}
    for o in a.option:
        common.update(parse_kv(o))
    configs = []
    for c in a.config:
        name, _, kv = c.partition(":")
        configs.append((name, parse_kv(kv)))
    pnp_memo = PnPMemo()
    inv = InversionMemo(store=InversionCache(a.inversion_cache)) if a.inversion_cache else InversionMemo()
    cache = MatchCache(a.match_cache) if a.match_cache else None
    out = []
    for p in pairs:
        ref, query = seq[p.ref], seq[p.query]
        T_gt = relative_pose(ref.T_world_cam, query.T_world_cam)
        for name, kv in configs:
            ctx = MethodContext(features=a.features, model_path=a.model, options={**common, **kv},
                                pnp_memo=pnp_memo, inversion_memo=inv, matcher=cache)
            method = get_method(a.method, ctx)
            seed_global_rngs(pair_seed(ctx.seed, p.ref, p.query))
            obs = Steps()
            c0 = time.process_time()
            r = method.estimate(ref, query, observers=[obs])
            cpu = time.process_time() - c0
            rec = {"ref": p.ref, "query": p.query, "config": name, "status": r.status, "cpu_s": cpu}
            if r.status == "ok":
                t, rd = pose_errors_np(r.T_query_ref, T_gt)
                t0, r0 = pose_errors_np(r.T_query_ref_init, T_gt)
                ref_info = r.extras.get("refine", {})
                acc = [row[3] for row in obs.rows if row[3] is not None]
                costs = [row[1] for row in obs.rows]
                rec.update(t_cm=100 * t, r_deg=rd, t0_cm=100 * t0, r0_deg=r0,
                           iters=ref_info.get("iterations"), rejected=ref_info.get("rejected"),
                           accepted=int(sum(acc)), converged=ref_info.get("converged", ""),
                           cost0=costs[0] if costs else None, cost=costs[-1] if costs else None,
                           refine_s=r.seconds.get("refine"),
                           pattern="".join("a" if x else "r" for x in acc))
                print(f"{p.ref}-{p.query} {name:>14}: cpu {cpu:6.2f} it {rec['iters']:>3} acc {rec['accepted']:>3} "
                      f"cost {rec['cost0']:.6g}->{rec['cost']:.6g} R {rd:.4f} (pnp {r0:.4f}) t {100*t:.3f} "
                      f"(pnp {100*t0:.3f}) | {rec['converged']} | {rec['pattern']}", flush=True)
            else:
                print(f"{p.ref}-{p.query} {name}: {r.status} {r.reason}", flush=True)
            out.append(rec)
    ok = [r for r in out if r["status"] == "ok"]
    print("\nmedians over the pairs PnP solved:")
    for name, _ in configs:
        rs = [r for r in ok if r["config"] == name]
        if not rs:
            continue
        med = lambda k: float(np.median([r[k] for r in rs]))  # noqa: E731
        print(f"  {name:>14}: n {len(rs)} cpu {med('cpu_s'):.2f} s, iters {med('iters'):.0f}, accepted "
              f"{med('accepted'):.0f}, R {med('r_deg'):.4f} (pnp {med('r0_deg'):.4f}), t {med('t_cm'):.3f} "
              f"(pnp {med('t0_cm'):.3f}) cm")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()

"""How each run's refinement stopped (docs/results.md §3.44): per run, over its solved pairs,
the median iterations taken, the median LM steps rejected, and how many pairs stopped for each
reason (``extras.refine.converged``).  A term that is rough at the scale of the LM's steps
rejects most of them and stops on ``lm_step_tol`` near wherever it started.  With warm-start
stages (``extras.warm_starts``: ``lm_fd_schedule``, ``pe_anneal``) each stage gets a row first,
with how far it (and the solve) moved from where the stage before it ended (§3.46).

    python scripts/refine_stops.py RUN/results.json [RUN2/results.json ...]
"""

from __future__ import annotations

import argparse
import collections
import json

import numpy as np


def _dist(A, B) -> tuple[float, float]:
    """(rotation angle in degrees, translation distance in cm) between two 4x4 poses."""
    A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
    c = np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1.0, 1.0)
    return float(np.degrees(np.arccos(c))), 100 * float(np.linalg.norm(A[:3, 3] - B[:3, 3]))


def _stage_name(w: dict) -> str:
    return ", ".join(f"{k}={w[k]:g}" for k in ("lm_fd_step", "pe_alpha") if k in w) or "stage"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+")
    a = ap.parse_args()
    print("| run | pairs | iterations (median) | rejected steps (median) | stopped because (pairs) "
          "| moved from the last stage's end R / t (median) |")
    print("|---|---|---|---|---|---|")
    med = lambda x: f"{np.median(x):g}" if x else "–"  # noqa: E731
    for path in a.runs:
        pairs = [p for p in json.loads(open(path).read())["pairs"] if p["status"] == "ok"]
        # the warm-start stages first (extras.warm_starts: lm_fd_schedule, pe_anneal), then the solve
        warm = [(p.get("extras") or {}).get("warm_starts") or [] for p in pairs]
        n_stages = max((len(w) for w in warm), default=0)
        for j in range(n_stages):
            ws = [w[j] for w in warm if len(w) > j]
            why = collections.Counter(w.get("converged") or ("ran every iteration" if "converged" in w else "not recorded")
                                      for w in ws)
            moved = [_dist(w[j]["T_query_ref"], w[j - 1]["T_query_ref"]) for w in warm
                     if j > 0 and len(w) > j and "T_query_ref" in w[j] and "T_query_ref" in w[j - 1]]
            mv = f"{np.median([m[0] for m in moved]):.3f} / {np.median([m[1] for m in moved]):.2f}" if moved else "–"
            print(f"| {path} · {_stage_name(ws[0])} | {len(ws)} | {med([w['iterations'] for w in ws])} | "
                  f"{med([w['rejected'] for w in ws if w.get('rejected') is not None])} | "
                  + "; ".join(f"{k}: {v}" for k, v in why.most_common()) + f" | {mv} |")
        ref = [(p.get("extras") or {}).get("refine") or {} for p in pairs]
        its = [r["iterations"] for r in ref if "iterations" in r]
        rej = [r["rejected"] for r in ref if "rejected" in r]
        why = collections.Counter(r.get("converged") or "ran every iteration" for r in ref)
        moved = [_dist(p["T_query_ref"], w[-1]["T_query_ref"]) for p, w in zip(pairs, warm)
                 if w and "T_query_ref" in w[-1]]
        mv = f"{np.median([m[0] for m in moved]):.3f} / {np.median([m[1] for m in moved]):.2f}" if moved else "–"
        print(f"| {path}{' · solve' if n_stages else ''} | {len(pairs)} | {med(its)} | {med(rej)} | "
              + "; ".join(f"{k}: {v}" for k, v in why.most_common()) + f" | {mv} |")


if __name__ == "__main__":
    main()

"""Seconds from the viewer's Stop to the end of each long loop (issue 24 item 4): a
solve, a basin map (within its start), a compare; each started, given ``--after``
seconds to be deep in its work, then stopped.  JSON to stdout.

    python scripts/viewer_stop_latency.py DATASET --ref A --query B [--model M.pt] [--method nerfels]
"""

from __future__ import annotations

import argparse
import json
import time


def main() -> int:
    from nerfels.eval.basin import BasinConfig
    from nerfels_viz.viser_app import ViewerApp
    from nerfels_viz.viser_app.panels.basin import BasinPanel
    from nerfels_viz.viser_app.panels.compare import ComparePanel

    p = argparse.ArgumentParser()
    p.add_argument("dataset")
    p.add_argument("--ref", required=True)
    p.add_argument("--query", required=True)
    p.add_argument("--model")
    p.add_argument("--method", default="planar")
    p.add_argument("--features", default="sift")
    p.add_argument("--after", type=float, default=3.0)
    a = p.parse_args()
    long = {"iters": "10000"}
    out = {}
    with ViewerApp(a.dataset, model=a.model, ref=a.ref, query=a.query, method=a.method, features=a.features,
                   port=0) as app:
        w = app.run(options=long)
        time.sleep(a.after)
        t0 = time.perf_counter()
        app.stop_solve()
        w.join(120)
        out["solve"] = {"stopped": w.stopped, "seconds": time.perf_counter() - t0, "events": len(w.recorder)}
        while app._seen != -2:
            time.sleep(0.01)
        basin = next(p for p in app.panels if isinstance(p, BasinPanel))
        basin.start(BasinConfig(grid=1, max_t_m=0.01, max_r_deg=1.0, per_cell=2), options=long)
        while basin.job is None:
            time.sleep(0.01)
        time.sleep(a.after)
        t0 = time.perf_counter()
        app.stop_solve()
        basin.wait(120)
        out["basin"] = {"seconds_with_final_map": time.perf_counter() - t0, "runs": len(basin.runs),
                        "status": app.gui["basin_status"].content}
        compare = next(p for p in app.panels if isinstance(p, ComparePanel))
        methods = ["planar", a.method] if a.method != "planar" else ["planar", "colour"]
        cw = compare.run(methods, options="iters=10000")
        time.sleep(a.after)
        t0 = time.perf_counter()
        app.stop_solve()
        cw.join(120)
        out["compare"] = {"seconds": time.perf_counter() - t0, "methods": methods, "stopped_in": cw.current,
                          "events": cw.n_events()}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

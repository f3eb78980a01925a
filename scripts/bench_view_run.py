"""One part of ``nerfels bench view`` on its own: the viewer's Run against solve on a
pair (``measure_run``), or the Run under another client's flood (``measure_flood``),
JSON to --out.  ``nerfels bench view`` runs both after its start and redraw figures;
this is for a loaded machine where one part is all the time allows.

    python scripts/bench_view_run.py run DATASET --model MODEL.pt --ref A --query B --repeats 2 --out f.json
    python scripts/bench_view_run.py flood DATASET --ref A --query B --repeats 2 --out f.json
    python scripts/bench_view_run.py run demo --repeats 1 --out f.json   # the demo's scene, model, pair

DATASET ``demo``: the demo's scene (rendered under --workdir once), model and pair.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from nerfels.jsonio import write_json
from nerfels.numerics import set_threads
from nerfels_viz.viser_app.bench import FLOOD_ITERS, measure_flood, measure_run


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("part", choices=["run", "flood"])
    p.add_argument("dataset")
    p.add_argument("--model")
    p.add_argument("--ref")
    p.add_argument("--query")
    p.add_argument("--workdir", default=str(Path(tempfile.gettempdir()) / "nerfels-bench-view"),
                   help="where DATASET demo renders its scene (default: under the temp folder, not the checkout)")
    p.add_argument("--method", default=None, help="default: nerfels with --model, else planar")
    p.add_argument("--features", default="sift")
    p.add_argument("--iters", type=int, default=FLOOD_ITERS, help="flood: the planar solve's iterations")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--out", required=True)
    a = p.parse_args()
    set_threads(1)
    if a.dataset == "demo":
        from nerfels.data.demo import ensure_scene, load_assets

        assets = load_assets()
        a.dataset, _ = ensure_scene(assets, Path(a.workdir), progress=False)
        a.model = a.model or assets.model
        a.ref, a.query = a.ref or str(assets.pair.ref), a.query or str(assets.pair.query)
    if a.ref is None or a.query is None:
        p.error("--ref and --query are needed (but for DATASET demo)")
    if a.part == "run":
        method = a.method or ("nerfels" if a.model else "planar")
        res = measure_run(a.dataset, a.model, a.ref, a.query, method, a.features, {}, a.repeats)
    else:
        res = measure_flood(a.dataset, a.ref, a.query, a.features, a.iters, a.repeats)
    write_json(a.out, res)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``nerfels bench view``: how fast the viewer answers a person (issue targets: the first
scene within 5 s of start, a step-slider redraw within 100 ms, on 2 cores).

Registered with ``nerfels bench`` through the ``nerfels.benchmarks`` entry point
(pyproject.toml), since the core never imports ``nerfels_viz``.  Two measurements:

- **start**: a fresh Python process (``python -m nerfels_viz.viser_app.bench DATASET``)
  starts the app as ``nerfels view DATASET --method pnp`` does (no pair: the trajectory
  screen) and reports, in seconds from the parent's spawn, when its imports are done,
  when the app has built its first scene (every trajectory frustum and point added,
  the server bound), when the page answers HTTP, and when the background pair search
  has filled the pair list.  The first run is cold for the file cache only; ``repeats``
  runs are reported with their best and median.
- **redraw**: in this process, a short ``planar`` solve of one pair (frames 0 and 4,
  ``sift``, 30 iterations, patches recorded; ``tiny``: ``gt`` matches, 5) is shown, then ``Controller.set_step``
  (what a slider move runs: the scene nodes and every panel's step update in one
  ``server.atomic()`` batch, strips encoded as PNG) is timed at every step.  That is
  the server's share of a redraw; the browser's WebGL frame after it is not measured.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

START_GOAL_S = 5.0
REDRAW_GOAL_S = 0.1


def _start_child(dataset: str) -> dict:
    """The child's side of **start** (module docstring): wall-clock stamps (``time.time``)."""
    stamps = {}
    import urllib.request

    from nerfels_viz.viser_app import ViewerApp
    from nerfels_viz.viser_app.panels.pairs import PairsPanel

    stamps["imported"] = time.time()
    app = ViewerApp(dataset, method="pnp", port=0)
    stamps["scene_built"] = time.time()
    with urllib.request.urlopen(app.url, timeout=30) as r:
        r.read()
    stamps["http_answered"] = time.time()
    panel = next(p for p in app.panels if isinstance(p, PairsPanel))
    deadline = time.time() + 120
    while panel.found is None and time.time() < deadline:
        time.sleep(0.01)
    stamps["pairs_listed"] = time.time()
    stamps["n_cameras"] = len(panel.trajectory.cameras)
    stamps["n_points"] = len(panel.trajectory.nodes["/trajectory/points"].points)
    stamps["n_pairs_found"] = None if panel.found is None else len(panel.found)
    app.close()
    return stamps


def measure_start(dataset: str | Path, repeats: int) -> dict:
    """**start** (module docstring), ``repeats`` fresh processes."""
    runs = []
    for _ in range(repeats):
        t0 = time.time()
        out = subprocess.run([sys.executable, "-m", "nerfels_viz.viser_app.bench", str(dataset)],
                             capture_output=True, text=True, timeout=300)
        if out.returncode != 0:
            raise RuntimeError(f"the viewer's start failed: {out.stderr.strip().splitlines()[-1:]}")
        stamps = json.loads(out.stdout.strip().splitlines()[-1])
        runs.append({k: (v - t0 if k in ("imported", "scene_built", "http_answered", "pairs_listed") else v)
                     for k, v in stamps.items()})
    first = sorted(r["http_answered"] for r in runs)
    return {"runs": runs, "seconds_to_scene_best": min(r["scene_built"] for r in runs),
            "seconds_to_http_best": first[0], "seconds_to_http_median": first[len(first) // 2],
            "goal_s": START_GOAL_S, "met": first[len(first) // 2] <= START_GOAL_S}


def measure_redraw(dataset: str | Path, tiny: bool = False) -> dict:
    """**redraw** (module docstring); ``tiny``: 5 iterations on ``gt`` matches (a tiny
    synthetic sequence has too few SIFT keypoints for PnP)."""
    import numpy as np

    from nerfels.data import open_sequence
    from nerfels_viz.viser_app import ViewerApp

    seq = open_sequence(dataset)
    ref, query = seq.names[0], seq.names[min(4, len(seq) - 1)]
    iters, features = (5, "gt") if tiny else (30, "sift")
    with ViewerApp(dataset, ref=ref, query=query, method="planar", features=features, port=0) as app:
        w = app.run(options={"iters": iters})
        w.join(600)
        deadline = time.time() + 30
        while app._seen != -2 and time.time() < deadline:  # the poll thread has shown the end
            time.sleep(0.02)
        status = "failed" if w.error or w.result is None else w.result.status
        reason = (w.error.strip().splitlines()[-1] if w.error else
                  "no result" if w.result is None else w.result.reason or None)
        n = len(app.timeline)
        times = []
        for k in list(range(n)) + list(range(n - 1, -1, -1)):  # forward then back, as a dragged slider
            t0 = time.perf_counter()
            app.set_step(k)
            times.append(time.perf_counter() - t0)
    t = np.array(times) if times else np.zeros(1)
    return {"pair": [ref, query], "method": "planar", "features": features, "iterations": iters, "solve": status,
            "reason": reason,
            "steps": n, "redraws": len(times), "median_s": float(np.median(t)), "p90_s": float(np.quantile(t, 0.9)),
            "max_s": float(t.max()), "goal_s": REDRAW_GOAL_S, "met": bool(np.quantile(t, 0.9) <= REDRAW_GOAL_S)}


def bench_view(ctx) -> dict:
    """The viewer: seconds from start to its first scene, step-slider redraw (goals 5 s, 100 ms)."""
    dataset = ctx.dataset
    if dataset is None:  # a small synthetic sequence of our own
        from nerfels.data.synth import SynthConfig, write_synthetic_sequence

        dataset = ctx.workdir / "view-synth"
        if not (dataset / "scene.json").exists():
            size = (96, 72) if ctx.tiny else (320, 240)
            write_synthetic_sequence(dataset, SynthConfig(seed=0, frames=8, width=size[0], height=size[1]),
                                     progress=False)
    return {"dataset": str(dataset), "start": measure_start(dataset, 1 if ctx.tiny else ctx.repeats),
            "redraw": measure_redraw(dataset, ctx.tiny)}


def main(argv: list[str] | None = None) -> int:
    """The child process of ``measure_start``: one start, its stamps as a JSON line."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m nerfels_viz.viser_app.bench DATASET", file=sys.stderr)
        return 2
    print(json.dumps(_start_child(argv[0])), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

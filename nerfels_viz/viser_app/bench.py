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
- **run** (issue 25's goal: the viewer's Run within ``RUN_GOAL_RATIO`` x ``nerfels
  solve``'s time; issue 21's: its first inversion step shown within ``FIRST_STEP_GOAL_S``):
  one pair (``--ref/--query``, default frames 0 and 4; with ``--model``, the default
  ``nerfels`` method, else ``planar``; without ``--dataset``, the demo's pair and
  model), solved ``repeats`` times each way, side by side in this process, in turns:
  **solve** is what ``nerfels solve`` runs (``pipeline.prepare_pair`` and ``estimate``,
  no observer), **view** is the app's Run (``Controller.run``, fresh memos as a first
  Run of the pair, with a websocket client in a process of its own reading every
  message, as a browser would) until its end is shown.  Reported: the medians, their
  ``ratio`` (the median of each turn's view / solve), the seconds to the first step
  shown, the CPU seconds of the solve thread and of the whole viewer process, the live
  redraws.
- **flood** (issue 24's goal: a client sending ``FLOOD_RATE`` messages a second cannot
  starve another client's Run): on the same app, a client process presses Run and times
  it until its status line shows the end, with and without a second client process
  moving the step slider ``FLOOD_RATE`` times a second meanwhile (in turns, ``repeats``
  each; a ``planar`` solve of ``FLOOD_ITERS`` iterations, the pair of **run**).
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

START_GOAL_S = 5.0
REDRAW_GOAL_S = 0.1
RUN_GOAL_RATIO = 1.3
FIRST_STEP_GOAL_S = 1.0
FLOOD_RATE = 1000.0  # messages a second
FLOOD_ITERS = 100
FLOOD_GOAL_RATIO = 1.3  # the flooded Run within this factor of the quiet one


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


def _wire(port: int, *args: str) -> subprocess.Popen:
    """A ``wire`` client process (``nerfels_viz.viser_app.wire``) on ``port``."""
    return subprocess.Popen([sys.executable, "-m", "nerfels_viz.viser_app.wire", str(port), *args],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _wire_result(proc: subprocess.Popen, timeout: float = 60) -> dict:
    out, _ = proc.communicate("", timeout=timeout)
    lines = out.strip().splitlines()
    if not lines:
        raise RuntimeError(f"the wire client exited with {proc.returncode} and printed nothing")
    return json.loads(lines[-1])


def _part(fn, *args) -> dict:
    """``fn(*args)``, or ``{"error": ...}``: one part failing keeps the others' figures."""
    try:
        return fn(*args)
    except Exception as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}


def _wait_shown(app, timeout: float) -> bool:
    """Wait until the poll thread has shown the end of the app's solve."""
    deadline = time.time() + timeout
    while app._seen != -2 and time.time() < deadline:
        time.sleep(0.01)
    return app._seen == -2


def _median(values):
    import numpy as np

    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def measure_run(dataset, model, ref: str, query: str, method: str, features: str, options: dict,
                repeats: int) -> dict:
    """**run** (module docstring)."""
    from nerfels.methods import MethodContext
    from nerfels.methods.memo import InversionMemo, PnPMemo
    from nerfels.pipeline import MethodSpec, prepare_pair
    from nerfels_viz.viser_app import ViewerApp

    turns = []
    with ViewerApp(dataset, model=model, ref=ref, query=query, method=method, features=features,
                   options=options, port=0) as app:
        reader = _wire(app.port, "read")
        try:
            for i in range(repeats):
                turn: dict = {}

                def solve():
                    spec = MethodSpec(method, MethodContext(features=features, options=dict(options),
                                                            model_path=None if model is None else Path(model)))
                    t0, c0 = time.perf_counter(), time.thread_time()
                    res = prepare_pair(app.pair, spec).estimate(observers=[])
                    turn.update(solve_seconds=time.perf_counter() - t0, solve_cpu_seconds=time.thread_time() - c0,
                                solve_status=res.status, solve_stages={k: float(v) for k, v in res.seconds.items()})

                def view():
                    app.memo, app.inversion_memo = PnPMemo(), InversionMemo()  # a first Run of the pair
                    p0, t0 = time.process_time(), time.perf_counter()
                    w = app.run()
                    shown = _wait_shown(app, 1800)
                    t1 = time.perf_counter()
                    first = getattr(app, "first_shown", None)  # (getattr: an older app measured alike)
                    turn.update(view_seconds=t1 - t0 if shown else None, view_solver_seconds=w.seconds,
                                view_solver_cpu_seconds=getattr(w, "cpu_seconds", None),
                                view_process_cpu_seconds=time.process_time() - p0,
                                first_step_seconds=None if first is None else first - t0,
                                live_redraws=getattr(app, "live_redraws", None), steps=len(app.timeline),
                                view_status=None if w.result is None else w.result.status,
                                status_line=app.gui["status"].content)

                for f in ((solve, view) if i % 2 == 0 else (view, solve)):  # in turns: neither always first
                    f()
                if turn.get("view_seconds") and turn.get("solve_seconds"):
                    turn["ratio"] = turn["view_seconds"] / turn["solve_seconds"]
                turns.append(turn)
        finally:
            client = _wire_result(reader)
    ratio, first = _median(t.get("ratio") for t in turns), _median(t.get("first_step_seconds") for t in turns)
    return {"pair": [ref, query], "method": method, "features": features, "options": dict(options),
            "turns": turns, "solve_seconds": _median(t.get("solve_seconds") for t in turns),
            "view_seconds": _median(t.get("view_seconds") for t in turns), "ratio": ratio,
            "goal_ratio": RUN_GOAL_RATIO, "met": ratio is not None and ratio <= RUN_GOAL_RATIO,
            "first_step_seconds": first, "first_step_goal_s": FIRST_STEP_GOAL_S,
            "first_step_met": first is not None and first <= FIRST_STEP_GOAL_S,
            "solve_cpu_seconds": _median(t.get("solve_cpu_seconds") for t in turns),
            "view_solver_cpu_seconds": _median(t.get("view_solver_cpu_seconds") for t in turns),
            "view_process_cpu_seconds": _median(t.get("view_process_cpu_seconds") for t in turns),
            "client_messages": client["messages"], "client_bytes": client["bytes"]}


def measure_flood(dataset, ref: str, query: str, features: str, iters: int, repeats: int,
                  rate: float = FLOOD_RATE) -> dict:
    """**flood** (module docstring)."""
    from nerfels.methods.memo import InversionMemo, PnPMemo
    from nerfels_viz.viser_app import ViewerApp

    turns = []
    with ViewerApp(dataset, ref=ref, query=query, method="planar", features=features, options={"iters": iters},
                   port=0) as app:
        run_uuid, status_uuid, step_uuid = (app.gui[k]._impl.uuid for k in ("run", "status", "step"))
        for i in range(repeats):
            for flooded in ((False, True) if i % 2 == 0 else (True, False)):
                flood = _wire(app.port, "flood", step_uuid, str(rate), "1") if flooded else None
                try:
                    time.sleep(0.5)
                    app.memo, app.inversion_memo = PnPMemo(), InversionMemo()  # every turn a first Run
                    calls0 = app.coalescer.calls
                    press = _wire(app.port, "press", run_uuid, status_uuid)
                    out = _wire_result(press, timeout=1800)
                    _wait_shown(app, 60)
                finally:
                    sent = _wire_result(flood) if flood is not None else None
                turns.append({"flooded": flooded, "seconds": out["seconds"], "status": out["status"],
                              "flood_sent": None if sent is None else sent["sent"],
                              "flood_dropped": None if sent is None else sent.get("dropped"),
                              "flood_rate": None if sent is None else sent["sent"] / max(sent["seconds"], 1e-9),
                              "callbacks_run": app.coalescer.calls - calls0})
    quiet = _median(t["seconds"] for t in turns if not t["flooded"])
    loud = _median(t["seconds"] for t in turns if t["flooded"])
    ratio = None if not quiet or loud is None else loud / quiet
    return {"pair": [ref, query], "method": "planar", "iterations": iters, "rate": rate, "turns": turns,
            "quiet_seconds": quiet, "flooded_seconds": loud, "ratio": ratio, "goal_ratio": FLOOD_GOAL_RATIO,
            "met": ratio is not None and ratio <= FLOOD_GOAL_RATIO}


def _run_pair(ctx) -> tuple:
    """``(dataset, model, ref, query, method, features, options)`` of **run**."""
    if ctx.dataset is None and not ctx.tiny:  # the demo's pair and model
        from nerfels.data.demo import ensure_scene, load_assets

        assets = load_assets()
        scene, _ = ensure_scene(assets, ctx.workdir / "demo-scene", progress=False)
        return scene, ctx.model or assets.model, str(assets.pair.ref), str(assets.pair.query), "nerfels", "sift", {}
    from nerfels.data import open_sequence

    seq = open_sequence(ctx.dataset)
    pair = getattr(ctx, "pair", None)
    ref, query = pair if pair else (seq.names[0], seq.names[min(4, len(seq) - 1)])
    if ctx.tiny:
        return ctx.dataset, None, ref, query, "planar", "gt", {"iters": 5}
    if ctx.model is not None:
        return ctx.dataset, ctx.model, ref, query, "nerfels", "sift", {}
    return ctx.dataset, None, ref, query, "planar", "sift", {}


def bench_view(ctx) -> dict:
    """The viewer: seconds from start to its first scene, step-slider redraw, a Run against
    solve, a Run under another client's flood (goals 5 s, 100 ms, 1.3x, 1.3x)."""
    dataset = ctx.dataset
    if dataset is None:  # a small synthetic sequence of our own
        from nerfels.data.synth import SynthConfig, write_synthetic_sequence

        dataset = ctx.workdir / "view-synth"
        if not (dataset / "scene.json").exists():
            size = (96, 72) if ctx.tiny else (320, 240)
            write_synthetic_sequence(dataset, SynthConfig(seed=0, frames=8, width=size[0], height=size[1]),
                                     progress=False)
    ctx_run = ctx if ctx.dataset is not None or not ctx.tiny else dataclasses.replace(ctx, dataset=Path(dataset))
    run_dataset, model, ref, query, method, features, options = _run_pair(ctx_run)
    repeats = 1 if ctx.tiny else ctx.repeats
    return {"dataset": str(dataset), "start": measure_start(dataset, 1 if ctx.tiny else ctx.repeats),
            "redraw": measure_redraw(dataset, ctx.tiny),
            "run": _part(measure_run, run_dataset, model, ref, query, method, features, options, repeats),
            "flood": _part(measure_flood, run_dataset, ref, query, "gt" if ctx.tiny else features,
                           5 if ctx.tiny else FLOOD_ITERS, repeats)}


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

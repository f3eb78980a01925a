"""README screenshots of the viser app: solve (or load) one pair, serve it, photograph it.

    python -m nerfels_viz.viser_app.screenshots runs/results/synth-s0 \\
        --model runs/train/synth-cpu/model.pt --ref frame-000000 --query frame-000004 \\
        --features sift --out docs/figures

writes ``OUT/viser-app.png`` (the last refine step: frustums, point cloud, Nerfel
spheres, the per-Nerfel strips) and ``OUT/viser-inversion.png`` (a step in the middle
of the second Nerfel's inversion: its hypotheses and crops), with headless Chromium
driven by Selenium (``nerfels_viz.viser_app.browser``).  ``--history run.npz`` shows a saved history
instead of solving; ``--save-history`` keeps the solve's.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def main(argv=None) -> int:
    from nerfels.solve.events import Recorder
    from nerfels_viz.viser_app import ViewerApp
    from nerfels_viz.viser_app.browser import DISMISS_TOASTS, Browser
    from nerfels_viz.viser_app.state import INVERSION

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dataset")
    p.add_argument("--model", default=None)
    p.add_argument("--ref", required=True)
    p.add_argument("--query", required=True)
    p.add_argument("--method", default="nerfels")
    p.add_argument("--features", default="sift")
    p.add_argument("--history", default=None, help="show this saved history instead of solving")
    p.add_argument("--save-history", default=None, help="save the solve's history here")
    p.add_argument("--out", default="docs/figures", help="folder for viser-app.png and viser-inversion.png")
    p.add_argument("--size", default="1600x1000", help="browser window WIDTHxHEIGHT")
    p.add_argument("--wait", type=float, default=6.0, help="seconds to let the page render")
    a = p.parse_args(argv)  # the app sets its threads (one: the default)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    w, h = (int(v) for v in a.size.lower().split("x"))

    app = ViewerApp(a.dataset, model=a.model, history=a.history, ref=a.ref, query=a.query, method=a.method,
                    features=a.features, port=0)
    try:
        if a.history is None:
            t0 = time.perf_counter()
            worker = app.run()
            worker.join()
            if worker.error:
                raise SystemExit(f"solve failed:\n{worker.error}")
            while app._seen != -2:  # the poll thread shows the finished run
                time.sleep(0.1)
            print(f"solved in {time.perf_counter() - t0:.1f} s: {app.gui['status'].content}")
            if a.save_history:
                rec = Recorder(wants=worker.recorder.wants)
                rec.events = worker.events()
                rec.save(a.save_history)
        tl = app.timeline
        with Browser(w, h) as b:
            b.open(app.url)
            b.wait_for_text(["Run", "Step"], timeout=60)
            app.show_step(len(tl) - 1)
            time.sleep(a.wait)
            b.script(DISMISS_TOASTS)
            time.sleep(0.5)
            b.screenshot(out / "viser-app.png")
            inv = [s.index for s in tl.steps if s.stage == INVERSION]
            if inv:
                nerfels = sorted({tl.steps[k].nerfel for k in inv}, key=lambda i: tl.inverted.index(i)
                                 if i in tl.inverted else 1e9)
                second = [k for k in inv if tl.steps[k].nerfel == nerfels[min(1, len(nerfels) - 1)]]
                app.show_step(second[len(second) // 2])
                time.sleep(a.wait / 2)
                b.script(DISMISS_TOASTS)
                time.sleep(0.5)
                b.screenshot(out / "viser-inversion.png")
        print(f"wrote {out / 'viser-app.png'}" + (f" and {out / 'viser-inversion.png'}" if inv else ""))
    finally:
        app.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

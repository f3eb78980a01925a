"""Tab "Solver": the joint refinement's own state at the selected step.

What the solver emits (``nerfels.solve.events.StepState``), shown as it stands at the
step: the solver, weighting and lambda of the run (its ``StageStart`` config), the
noise model's scales once the stage has ended (``StageEnd`` result: ``sigma_px``,
``sigma_photo``); per step the Levenberg-Marquardt damping and whether the step that
led here was accepted, the accepted / rejected counts so far, the raw loss terms and
the per-term costs after the weighting (``StepState.costs``: what the solver
minimises, divided by the noise scales under ``weighting=noise``), the coarse-to-fine
level, and per patch the affine brightness gain and bias (``StepState.brightness``,
``affine_brightness=true`` or ``brightness=patch``) or the frame's shared ones (``StepState.frame_brightness``,
``brightness=frame|frame-rgb``).  Plots, the step marked (``markers``): the costs per term
and log10 of the damping over the iterations (a linear axis: uPlot's log ticks print
1e-10 as 0).

GUI names (``app.gui``): ``solver_state`` (markdown), ``solver_costs``,
``solver_damping``.  ``solver_state(tl, k)`` gives the numbers the table shows.
"""

from __future__ import annotations

import numpy as np
import viser

from nerfels_viz.viser_app.panels.base import Panel
from nerfels_viz.viser_app.panels.markers import MarkedPlot, stage_marker
from nerfels_viz.viser_app.state import REFINE

COST_COLOURS = {"reprojection": "#2e86ab", "photometric": "#e4572e", "total": "#444444"}


def solver_state(tl, k: int) -> dict:
    """The refinement's state at global step ``k`` of ``tl``: ``stage``, ``step``,
    ``solver``, ``weighting``, ``lambda_photo``, ``sigma_px``, ``sigma_photo`` (None
    until the stage ends), ``lr``, ``damping``, ``accepted`` (of the step that led
    here; None at the start or under Adam), ``n_accepted`` / ``n_rejected`` (LM steps so
    far), ``losses``, ``costs``, ``level``, ``brightness`` (``[P, 2]`` or None),
    ``frame_brightness`` (``[C, 2]``: the shared gain and bias of ``brightness=frame`` or
    per channel of ``frame-rgb``, or None)."""
    s = tl.steps[k]
    e = s.event
    start = tl.stage_starts.get(s.stage)
    joint = (start.config.get("joint") or {}) if start is not None else {}
    end = tl.results.get(s.stage, {})
    seen = [t.event.accepted for t in tl.steps[: k + 1] if t.stage == s.stage and t.nerfel == s.nerfel]
    return {
        "stage": s.stage, "step": s.step, "solver": joint.get("solver"), "weighting": joint.get("weighting"),
        "lambda_photo": joint.get("lambda_photo"), "sigma_px": end.get("sigma_px"),
        "sigma_photo": end.get("sigma_photo"), "lr": e.lr, "damping": e.damping, "accepted": e.accepted,
        "n_accepted": sum(a is True for a in seen), "n_rejected": sum(a is False for a in seen),
        "losses": dict(e.losses), "costs": None if e.costs is None else dict(e.costs), "level": e.level,
        "brightness": e.brightness, "frame_brightness": getattr(e, "frame_brightness", None),
    }


def _g(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def state_markdown(st: dict) -> str:
    """The table of ``solver_state``'s numbers."""
    rows = [("stage, iteration", f"{st['stage']} {st['step']}"),
            ("solver / weighting", f"{st['solver'] or '-'} / {st['weighting'] or '-'}, lambda {_g(st['lambda_photo'])}")]
    if st["sigma_px"] is not None:
        rows.append(("noise scales", f"sigma_px {_g(st['sigma_px'])} px, sigma_photo {_g(st['sigma_photo'])}"))
    if st["damping"] is not None:
        step = {True: "accepted", False: "rejected", None: "(start)"}[st["accepted"]]
        rows += [("LM damping", _g(st["damping"])), ("step that led here", step),
                 ("accepted / rejected so far", f"{st['n_accepted']} / {st['n_rejected']}")]
    else:
        rows.append(("learning rate", _g(st["lr"])))
    if st["level"] is not None:
        rows.append(("coarse-to-fine level", str(st["level"])))
    rows += [(f"loss: {n}", _g(v)) for n, v in st["losses"].items()]
    if st["costs"]:
        total = sum(st["costs"].values())
        rows += [(f"cost after weighting: {n}", f"{_g(v)}" + (f" ({100 * v / total:.3g}%)" if total > 0 else ""))
                 for n, v in st["costs"].items()]
    out = ["| | |", "|---|---|"] + [f"| {a} | {b} |" for a, b in rows]
    b = st["brightness"]
    if b is not None:
        out += ["", "| patch | gain | bias |", "|---|---|---|"] + [
            f"| {p} | {g:.4f} | {bias:+.4f} |" for p, (g, bias) in enumerate(np.asarray(b))]
    fb = st.get("frame_brightness")
    if fb is not None:
        names = ["all channels"] if len(fb) == 1 else ["R", "G", "B"]
        out += ["", "| shared brightness | gain | bias |", "|---|---|---|"] + [
            f"| {n} | {g:.4f} | {bias:+.4f} |" for n, (g, bias) in zip(names, np.asarray(fb))]
    return "\n".join(out)


class SolverPanel(Panel):
    """The "Solver" tab (module docstring)."""

    def __init__(self, app):
        super().__init__(app)
        self.tab = app.dock.add_tab("Solver", viser.Icon.ADJUSTMENTS)
        with self.tab:
            app.gui["solver_state"] = app.server.gui.add_markdown("no steps yet")
        self.plots = {"solver_costs": MarkedPlot(app, self.tab, "solver_costs", "costs after weighting (log)", True),
                      "solver_damping": MarkedPlot(app, self.tab, "solver_damping", "log10 LM damping", False)}

    def on_timeline(self, tl, live: bool = False) -> None:
        steps = [s for s in tl.steps if s.stage == REFINE]
        if len(tl) == 0 or not steps:
            self.app.gui["solver_state"].content = "no refinement steps yet"
            for p in self.plots.values():
                p.hide()
            return
        x = np.array([s.step for s in steps], np.float64)
        costed = [s for s in steps if s.event.costs]
        if len(costed) == len(steps) and len(steps) >= 2:
            terms = list(steps[0].event.costs)
            ys = [np.array([s.event.costs.get(t, np.nan) for s in steps], np.float64) for t in terms]
            ys.append(np.array([s.event.losses.get("total", np.nan) for s in steps], np.float64))
            self.plots["solver_costs"].set(x, ys, terms + ["total"], [COST_COLOURS.get(t, "#888") for t in terms]
                                           + [COST_COLOURS["total"]])
        if all(s.event.damping is not None for s in steps) and len(steps) >= 2:
            self.plots["solver_damping"].set(x, [np.log10([s.event.damping for s in steps])], ["log10 damping"],
                                             ["#a23b72"])
        else:
            self.plots["solver_damping"].hide()

    def on_step(self, tl, k: int) -> None:
        s = tl.steps[k]
        if s.stage != REFINE and not any(t.stage == REFINE for t in tl.steps):
            self.app.gui["solver_state"].content = f"{s.stage} step {s.step}: the solver state is the refinement's"
        else:
            st = solver_state(tl, k if s.stage == REFINE else self._nearest_refine(tl, k))
            self.app.gui["solver_state"].content = state_markdown(st)
        for p in self.plots.values():
            p.mark(stage_marker(tl, k, REFINE))

    @staticmethod
    def _nearest_refine(tl, k: int) -> int:
        """The refine step shown for a step of another stage: the first refine step
        before the refinement, the last after it."""
        idx = [s.index for s in tl.steps if s.stage == REFINE]
        return idx[0] if k < idx[0] else idx[-1]


__all__ = ["SolverPanel", "solver_state", "state_markdown"]

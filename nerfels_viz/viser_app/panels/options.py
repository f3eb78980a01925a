"""The refinement options a debugging session changes most, as fields of their own.

``add_option_fields`` puts five fields under the free-text **Options** of the controls
(``controls.ControlsPanel``): **Preset** (``JointConfig``'s presets: ``paper`` is the
paper's Adam-200, ``fast`` the refining methods' default), **Solver** (``adam`` | ``lm`` |
a registered solver), **Weighting** (``paper`` | ``noise``), **Lambda** (``lambda_photo``)
and **Iterations** (``iters``), each starting at "method default" (the first dropdown
entry, an empty box), which passes nothing, so a method without these options (``pnp``,
``dense``) still runs.  Solver, Weighting, Lambda and Iterations override single fields
of the preset: Solver ``adam`` on the default preset is Adam on ``fast``'s noise
weighting, not the paper's configuration (that is Preset ``paper``).  ``gui_options`` reads
the free text (where the app's ``--option`` defaults stay) and the five fields into
one option dict for a run; an option given in both is a ConfigError naming it.

What a changed option re-runs: every run of the app is built with the controller's
``nerfels.methods.memo.PnPMemo``, so a run whose features, keypoint noise and PnP
options equal an earlier run's on the same pair reuses that run's matches and PnP
and only refines again (these five fields, ``n_select``, a patch option, the gizmo
start); a changed feature preset, noise or PnP option (``ransac_px``, ``lift_*``)
matches and solves PnP afresh.

GUI names (``app.gui``): ``preset``, ``solver``, ``weighting``, ``lambda``, ``iters``.
"""

from __future__ import annotations

from typing import Any

from nerfels.errors import ConfigError
from nerfels.solve.solvers import available_solvers

DEFAULT = "method default"
# The registry's solvers (nerfels.solve.solvers loads no torch; the field lists those
# registered when it is built) and nerfels.solve.joint's PRESETS and WEIGHTINGS, written out:
# importing joint loads torch, seconds the first screen need not wait
# (tests/viz/test_viser_options.py checks they agree)
SOLVERS = available_solvers()
PRESETS = ("paper-real", "paper", "paper-synthetic", "noise", "fast")
WEIGHTINGS = ("paper", "noise")
FIELDS = {"preset": "preset", "solver": "solver", "weighting": "weighting", "lambda": "lambda_photo", "iters": "iters"}
"""GUI name -> the method option it sets."""


def add_option_fields(gui, g: dict) -> None:
    """Add the five fields (module docstring), each at "method default", to ``gui``
    (inside the caller's folder), named in ``g``.  The app's default options
    (``--option``) stay in the free text."""
    for name, label, values, hint in (
            ("preset", "Preset", PRESETS, "the refinement's configuration: paper = the paper's Adam-200, "
                                          "fast = the default (LM on the noise model); the fields below "
                                          "override single settings of it"),
            ("solver", "Solver", available_solvers(), "joint refinement solver: Adam, "
                                                        "Levenberg-Marquardt or a registered one (on the "
                                                        "preset's weighting and iterations)"),
            ("weighting", "Weighting", WEIGHTINGS, "paper: Eq. 3 as written; noise: each term whitened by its "
                                                  "noise scale")):
        g[name] = gui.add_dropdown(label, (DEFAULT, *values), initial_value=DEFAULT, hint=hint)
    for name, label, hint in (("lambda", "Lambda", "lambda_photo: weight of the photometric term (empty: the "
                                                   "method's default)"),
                              ("iters", "Iterations", "refinement iterations (empty: the method's default)")):
        g[name] = gui.add_text(label, initial_value="", hint=hint)


def gui_options(g: dict, text_options: dict[str, str]) -> dict[str, str]:
    """The options of a run: ``text_options`` (the free text, parsed) plus every field
    not at "method default"; ConfigError for an option given in both."""
    out = dict(text_options)
    for name, key in FIELDS.items():
        value = str(g[name].value).strip()
        if value in ("", DEFAULT):
            continue
        if key in out:
            raise ConfigError(f"option {key!r} given twice: in Options ({key}={out[key]}) and in the "
                              f"{g[name].label} field ({value}); clear one")
        out[key] = value
    return out


__all__ = ["add_option_fields", "gui_options", "FIELDS", "DEFAULT", "PRESETS", "SOLVERS", "WEIGHTINGS"]

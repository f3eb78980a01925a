"""Joint PnP + photometric pose refinement (paper, section 5, Eq. 3).

Starting from the PnP pose ``T_init``, minimise over the twist ``xi`` (``[omega, v]``,
initialised to 0) with ``T = se3_exp(xi) @ T_init`` (left update, docs/conventions.md):

    L(T) = sum_i rho(|pi(T X_i) - x_i|^2)                                (px^2)
         + lambda_photo * (1 / |M|) sum_{s in M} |c_s(T) - I_q(uv_s(T))|^2   (colour^2)

- the first term runs over the PnP inliers: reference points ``X_i`` (metres, reference
  camera) and their query keypoints ``x_i`` (pixels); squared pixel distances, summed,
  with an optional robust ``rho`` (``none``: ``r^2``; ``huber``: ``r^2`` for
  ``r <= s``, else ``2 s r - s^2``; ``cauchy``: ``s^2 log(1 + r^2 / s^2)``, ``s`` =
  ``robust_scale_px``; all equal ``r^2`` for small ``r``, so lambda keeps its meaning);
- the second runs over ``M``, the union of the patch masks of a ``PatchModel``
  (``nerfels.solve.patches``): samples of all patches together (a query pixel reached
  by two patches counts twice), colours in ``[0, 1]``, squared norm of the RGB
  difference, *averaged* over the samples.  The query image is sampled bilinearly at
  the model's query pixels.  No samples: the term is 0.

With these units the paper's ``lambda_photo`` (1000 real, 10000 synthetic) weighs a
mean colour error of 0.01 (a tenth of the colour range, squared) like 10 or 100 px^2 of
summed reprojection error.

Photometric only (the paper's first ablation, section 6.3): ``reprojection=False``
drops the first term, ``L(T) = lambda_photo * photometric``.  The reprojection error
is still computed and reported in ``history["reprojection"]`` (a diagnostic of where
the keypoints land), but it is no part of ``total`` and sends no gradient, so the
keypoints do not influence the result.  Without the geometric term a step whose
Nerfels cover no query pixel has no loss at all (0, a flat minimum that would always
be "best"), so such a step stops the run like a non-finite one (``fallback``, best
iterate *with* photometric samples, at worst ``T_init``).

Initial-pose perturbation (the ablations' initial-error bins): ``perturb_pose`` moves
a pose by a seeded rigid motion whose pose error against the unperturbed pose is
exactly the requested translation (metres) and rotation (degrees).

Optimiser (paper, "Real-World Results"): Adam, learning rate ``1e-2``, exponential
decay ``0.8``, 200 iterations.  The paper does not say what the decay is per; the
method builds on iNeRF, whose published optimiser sets ``lr * 0.8 ** ((k + 1) / 100)``
after step ``k``, i.e. a smooth decay by 0.8 every 100 steps, and that is what
``lr_decay=0.8, lr_decay_steps=100`` do: update ``k`` (0-based) uses
``lr * lr_decay ** (k / lr_decay_steps)``.  Presets: ``paper-real`` (``JointConfig()``'s
settings, also ``paper``: ``lambda_photo = 1000``, 200 iterations), ``paper-synthetic``
(``lambda_photo = 10000`` and the 1000 iterations of the paper's synthetic experiment),
``noise`` and ``fast`` (Levenberg-Marquardt on the noise model below; ``fast`` stops when
a step's predicted decrease is below ``lm_gain_tol = 1e-5`` of the cost and damps by the
gain ratio, and is what the refining methods use when no preset is given,
``nerfels.methods.refine.DEFAULT_PRESET``; docs/results.md §3.22).

Noise model (``weighting="noise"``, issue 11): instead of a bare ``lambda_photo`` whose
meaning changes with the number of inliers and pixels, each term is a *mean* of
residuals whitened by its noise scale,

    L(T) = (1 / N) sum_i rho(r_i^2 / sigma_px^2) + lambda_photo (1 / |M|) sum_s rho_c(e_s^2 / sigma_photo^2)

with ``sigma = 1.4826 MAD`` of the residual components, floored (``sigma_px_min``,
``sigma_photo_min``): ``sigma_px`` over the keypoints (the PnP stage passes the value at
its own solution, ``nerfels.methods.refine.refine_from_pnp``), ``sigma_photo`` over the
patch samples at the start pose.  Duplicating every match or pixel leaves the minimiser
unchanged, and ``lambda_photo = 1`` trusts both terms equally.  With the PnP stage's own
kernel and matches the reprojection term is PnP's final objective, so at
``lambda_photo = 0`` the refinement returns PnP's pose.

Never a NaN pose: a non-finite loss or gradient stops the run, and the result is the
lowest-loss finite iterate seen (at worst ``T_init``), with ``status = "fallback"`` and
the reason in ``message``.

Coarse to fine (``blur_sigmas``, e.g. ``(4, 2, 1, 0)``): the bilinear photometric
gradient only sees about a pixel, so a start several pixels off stalls.  The run goes
through one level per sigma, coarse to fine; at level ``l`` the query image and the
patch model's own images are blurred by ``sigma_l`` pixels alike
(``nerfels.solve.blur.blur_rgb``; the caller's ``level_inputs(sigma)`` gives both,
level sigma 0 uses ``query_image`` and ``patch_model`` as given).  Each level starts at
the pose the previous one ended at, with a fresh optimiser state (Adam's moments, LM's
damping) and, under ``weighting=noise``, noise scales re-estimated at that pose (the
blur lowers the colour noise).  Adam gives level ``l`` the updates up to
``round(iters (l + 1) / L)`` (the learning-rate schedule runs on over the whole run);
LM runs each level to convergence or ``iters`` iterations.  Step indices run on across
levels (``StepState.level`` and ``history["level"]`` say which); losses of different
levels are different objectives, so ``returned="best"`` and the fallback choose among
the iterates of the level the run ended in; a run whose pose ends above the start's
cost on the finest level returns the start (with a message).  ``()`` is one level on
the images as given, the run without this option, bit for bit.

Solvers (``JointConfig.solver``): the objective is a ``nerfels.solve.problem.Problem``
(``JointOptimizer``: the cost as two ``ResidualBlock``s, reprojection and photometric,
with their Jacobians in the left twist) and the solver one of the registry's
(``solve.problem.make_solver``): ``"adam"`` (the paper, on the twist by autograd) or
``"lm"`` (Levenberg-Marquardt with IRLS on the blocks' normal equations,
``nerfels.solve.lm``), or any solver registered with ``register_solver``
(docs/architecture.md, "Adding a solver").  One loop (``solve.problem.Minimisation``)
runs every solver: the same stopping rule, history, fallback and events.

Steps and observers: ``JointOptimizer`` does one update per ``step()`` (drivers may
stop, inspect or resume); ``refine_pose`` runs it to the end.  Step ``k`` evaluates the
loss at the pose before update ``k``; the evaluation at step ``iters`` gives the final
pose's loss, so the patch model renders ``iters + 1`` times, whatever the observers
(``nerfels.solve.events`` for what they receive).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from nerfels._config import Config, check_fields
from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.numpy_ops import is_rigid
from nerfels.geometry.se3 import se3_exp, transform_points
from nerfels.solve.events import Emitter, PatchImages, StageEnd, StageStart, StepState
from nerfels.solve.lm import (DAMPING_RULES, JACOBIAN_METHODS, ROBUST_LOSSES, ResidualBlock, bilinear_derivative,
                              central_differences, patch_jacobian, reprojection_jacobian, robust_loss, robust_sigma, student_sigma)
from nerfels.solve.optim import Adam, StepInfo
from nerfels.solve.problem import DecayingRate, Evaluation, Minimisation, Problem, Stop
from nerfels.solve.solvers import available_solvers, make_solver
from nerfels.solve.patches import PatchModel, PatchPrediction, sample_bilinear

RETURNED = ("final", "best")  # JointConfig.returned
SOLVERS = ("adam", "lm")  # JointConfig.solver's built-ins (solve.problem: registered ones are accepted too)
WEIGHTINGS = ("paper", "noise")  # JointConfig.weighting
PHOTO_WEIGHTS = ("mean", "chi2", "sandwich", "chi2+terms")  # JointConfig.photo_weight (solve.calibration)
GUARDS = ("none", "terms")  # JointConfig.guard
LM_ACCEPT = ("exact", "smoothed")  # JointConfig.lm_accept
LOSS_TERMS = ("reprojection", "photometric", "total")
PHOTO_ROBUST = (*ROBUST_LOSSES, "student-t")  # JointConfig.robust_photo

_PRESETS: dict[str, dict[str, Any]] = {
    "paper-real": {},
    "paper": {},  # the paper's real-data configuration under its short name
    "paper-synthetic": {"lambda_photo": 10000.0, "iters": 1000},
    # Levenberg-Marquardt on the noise-model objective (module docstring, "Noise model").
    "noise": {"solver": "lm", "weighting": "noise", "lambda_photo": 1.0, "iters": 50},
    # The refining methods' default since issue 21 (docs/results.md §3.22): ``noise`` with a
    # stopping rule and damping update suited to a cost that is not smooth below ~1e-5 of
    # itself (float32 bakes, bilinear kinks): stop when the step's predicted decrease is
    # below 1e-5 of the cost, and damp by the gain ratio (``solve.lm.Damping``).
    "fast": {"solver": "lm", "weighting": "noise", "lambda_photo": 1.0, "iters": 50,
             "lm_damping_rule": "gain-ratio", "lm_gain_tol": 1e-5},
}
PRESETS = tuple(_PRESETS)
# JointConfig.brightness: none, per-patch affine, one shared gain + bias, one per channel
BRIGHTNESS_MODELS = ("none", "patch", "frame", "frame-rgb")


@dataclass(frozen=True)
class JointConfig(DecayingRate, Config):
    """Settings of the joint optimisation (module docstring for the loss and units).

    Attributes:
        iters: updates (paper, Adam: 200 real, 1000 synthetic; a second-order solver:
            at most this many iterations per coarse-to-fine level).
        lr: initial learning rate on the twist (radians / metres per unit; paper 1e-2).
        lr_decay: factor the rate decays by every ``lr_decay_steps`` updates (paper 0.8).
        lr_decay_steps: decay period in updates, applied smoothly (iNeRF: 100).
        lambda_photo: weight of the photometric term (paper 1000 real, 10000 synthetic).
        robust: ``"none"``, ``"huber"`` or ``"cauchy"`` on the reprojection term.
        robust_scale_px: the robust loss's scale ``s`` in pixels.
        emit_every: observers get a ``StepState`` every this many steps (and the last).
        reprojection: keep the reprojection term (default); False optimises
            ``lambda_photo * photometric`` alone (module docstring; ablation).
        returned: which iterate a run that finished normally returns: ``"final"``
            (default, the paper: the pose after the last update) or ``"best"`` (the
            lowest total loss seen, which guards against a rising loss in the last
            steps at the price of departing from the paper's procedure).
        solver: ``"adam"`` (the paper) or ``"lm"`` (Levenberg-Marquardt with IRLS,
            ``nerfels.solve.lm``; ``iters`` then caps the LM iterations, accepted or
            rejected, and ``lr*`` are unused), or a solver registered with
            ``nerfels.solve.problem.register_solver``.
        weighting: ``"paper"`` (Eq. 3 as written: summed px^2 + lambda_photo x mean
            colour^2) or ``"noise"`` (module docstring: each term a mean of residuals
            whitened by its robustly estimated noise scale; ``lambda_photo`` then weighs
            the photometric mean against the reprojection mean, 1 = equal trust).
        robust_photo: ``"none"``, ``"huber"`` or ``"cauchy"`` on the photometric term
            (per sample, on the RGB difference's norm), or ``"student-t"`` (``weighting=noise``
            only; the ``direct`` method's kernel, docs/results.md §3.31): ``rho(s) = nu
            log(1 + s / nu)`` of ``s = |e|^2 / sigma_photo^2`` (the Cauchy kernel of scale
            ``sqrt(nu) sigma_photo``), with ``sigma_photo`` the Student-t scale of the colour
            residuals (``solve.lm.student_sigma``, ``d = 3``) re-estimated at every
            linearisation point of a second-order solver (after each accepted step; held
            while a step is tried) instead of once per level.
        robust_photo_scale: its scale: colour units under ``paper``, multiples of the
            estimated ``sigma_photo`` under ``noise`` (unused by ``student-t``).
        photo_student_nu: the Student-t degrees of freedom of ``robust_photo="student-t"``
            (Kerl et al.: 5).
        sigma_px_min: floor of the estimated reprojection noise (px, ``noise`` only).
        sigma_photo_min: floor of the estimated colour noise (``noise`` only).
        affine_brightness: per-patch gain and bias on the predicted colours (DSO's
            affine brightness), solved in closed form at every evaluation; the same as
            ``brightness="patch"`` (kept for the presets and old command lines).
        brightness: the brightness model of the photometric term (issue 20 item 5):
            ``"none"`` (default), ``"patch"`` (per-patch gain and bias, as
            ``affine_brightness``), ``"frame"`` (one gain and bias shared by every
            patch and channel: an exposure change of the query against the reference)
            or ``"frame-rgb"`` (a gain and bias per channel shared by every patch: the
            exposure and the white balance).  All are solved in closed form at every
            evaluation (``affine_brightness`` / ``frame_brightness``: masked linear
            least squares of the observed on the predicted colours).  The shared
            models' Gauss-Newton Jacobian is projected off their 2 (``frame``) or 6
            (``frame-rgb``) brightness directions (Kaufman's variable projection,
            ``project_brightness``), so the pose Hessian is the Schur complement of the
            brightness: what LM with the brightness as extra parameters would see; the
            gradient is the exact one of the brightness-minimised cost (envelope
            theorem), under Adam too (autograd with the fit held fixed).  ``patch``
            keeps its fixed-gain Jacobian (bit for bit as before).
        lm_damping: initial Marquardt damping ``mu`` (relative to diag(H)).
        lm_step_tol: LM stops when the step's norm (rad / m) is below this.
        lm_cost_tol: LM stops when an accepted step lowers the cost by less than this
            fraction of it.
        lm_gain_tol: LM stops, before trying a step, when the decrease the Gauss-Newton
            model predicts for it is below this fraction of the cost (0: off;
            ``solve.optim.LevenbergMarquardt``).
        lm_damping_rule: ``"marquardt"`` (mu / 10 on an accepted step, x 10 on a rejected
            one) or ``"gain-ratio"`` (the accepted step's actual / predicted decrease
            decides: ``solve.lm.Damping``).
        lm_jacobian: how LM differentiates the patch model's colours (``solve.lm.patch_jacobian``):
            ``"auto"`` (default: reverse mode per ray for the Nerfels, forward mode for the
            other patch models, central differences where neither applies), or one of
            ``"reverse-per-ray"``, ``"forward-ad"``, ``"central-differences"`` (the 12-render
            reference, the only one before issue 21), or ``"secant"``: every residual
            differenced over ``+-lm_fd_step`` (``term_blocks``' ``fd_step``: the keypoints'
            projections, and the patch colours with the query image sampled at their moved
            pixels), the slope of the cost over that step.  For the Nerfels and the splat,
            whose query pixels are fixed, ``"secant"`` is ``"central-differences"`` at the
            same step; for ``planar`` and ``colour`` only ``"secant"`` smooths the query
            image (``"central-differences"`` keeps its local gradient at each pixel).
        lm_fd_step: the step (rad and m of the left twist) of the ``central-differences``
            and ``secant`` Jacobians (default 1e-6: the derivative).  A step of millimetres makes it a
            secant: the slope the cost has over that distance, smoothing structure finer
            than the step (docs/results.md §3.42's ``--fd-step``; §3.46).
        lm_fd_schedule: secant stages run before the solve (docs/results.md §3.46): for each
            step ``h`` in order (e.g. ``(0.004, 0.001)``, coarse to fine) a refinement with
            ``lm_jacobian="secant"`` and ``lm_fd_step=h``, each started where
            the last ended; the solve itself then runs with the config's own
            ``lm_jacobian`` / ``lm_fd_step``.  The photometric methods apply it
            (``methods.refine.RefineMethod``) under a second-order solver; a gradient
            solver ignores it, as it does every ``lm_`` option.  ``()`` (default): none.
        lm_accept: the cost a secant LM (``lm_jacobian="secant"`` and every
            ``lm_fd_schedule`` stage) accepts its steps on (docs/results.md §3.50):
            ``"exact"`` (default) the cost at the pose, or ``"smoothed"`` the cost averaged
            over the secant's own stencil, the 12 poses ``exp(+-h e_j) T`` whose renders
            the secant Jacobian makes (``scripts/secant_costs.py --smooth``'s average; the
            centre is left out, so a dip narrower than ``h`` at the pose does not hold
            it).  Under ``"smoothed"`` LM's cost, its gain ratio and its acceptance use
            that average, the step is still solved from the secant Jacobian and the
            centre's residuals, and each trial renders its stencil, which is the next
            step's Jacobian when the trial is accepted (a trial costs 13 renders, a
            step no more).  The result's info records ``lm_accept`` under a secant and,
            smoothed, ``smoothed_initial`` / ``smoothed_final``; the history
            ``smoothed``.  Needs a secant (``lm_jacobian="secant"`` or a schedule); a
            solve without one keeps the exact cost.
        blur_sigmas: coarse-to-fine schedule (module docstring, "Coarse to fine"):
            Gaussian blurs in pixels applied to the query image and to the images the
            patch model predicts from, one level each, in this order (e.g. ``(4.0,
            2.0, 1.0, 0.0)``); ``()`` (default): one level on the images as given.
        query_blur_px: a Gaussian blur (pixels) of the query image alone, on every
            level, so that a patch model whose predictions are smoother than a pixel
            (a splat's footprints, a Nerfel's crop resolution) is compared with an
            image of the same sharpness (issue 20 item 5; 0, the default: as given).
        query_blur_match: a per-patch matched query blur (issue 20): candidate Gaussian
            sigmas in pixels (e.g. ``(0, 0.5, 1, 1.5, 2, 3)``); each patch's query
            samples then come from the query (after ``query_blur_px``) blurred by the
            candidate that minimises that patch's own photometric cost at the start pose
            of each level (``JointResult.info["query_blur_match"]`` lists the choices);
            ``()`` (default): every patch sees the same query.
        query_prefilter: an anti-aliasing prefilter of the query per patch (issue 20):
            each patch's query samples come from the query (after ``query_blur_px``)
            blurred by a Gaussian of ``query_prefilter`` times its own grid spacing in
            pixels (``nerfels.solve.fidelity.prefilter_sigmas``; a ``16 x 16`` grid over a
            sphere 300 px wide samples every 20 px), fixed at each level's start; 0
            (default): the pixels as given.  Not with ``query_blur_match``.
        photo_weight: under ``weighting=noise``, how the photometric term is weighed
            against the keypoints' mean: ``"mean"`` (default: the whitened mean over the
            samples, module docstring) or calibrated by what the term knows
            (``nerfels.solve.calibration``; docs/results.md §3.28): ``"chi2"`` or
            ``"sandwich"``, the whitened *sum* over the samples (the term's formal
            information) divided by the variance inflation ``k >= 1`` its patches'
            scatter measures at the start pose (``chi2``: the chi-square consistency
            ratio; ``sandwich``: the clustered sandwich covariance's; ``chi2+terms``:
            ``chi2``'s, raised until the photometric and the keypoints' shifts agree within
            their covariances), on the scale of
            the keypoints' mean: ``lambda_photo / (N_keypoints sigma_photo^2 k)`` per
            sample.  ``JointResult.info["photo_calibration"]`` lists each estimate.
        photo_weight_passes: with a calibrated ``photo_weight`` and a second-order
            solver: 2 (default) estimates the noise scales and the inflation again where
            the first solve ends (the start's own error enters the inflation only through
            the nonlinearity, ``solve.calibration``, but it inflates the colour scale) and,
            when the photometric weight changed by more than 10%, solves on from there
            with them (on the finest level); 1: the start's only.
        guard: whether the refinement must be supported to be returned: ``"none"``
            (default: the solve's pose) or ``"terms"`` (docs/results.md §3.35): at the
            start, the photometric term's shift and the keypoints' must agree within
            their covariances, the photometric one inflated by its patches' scatter
            (``solve.calibration``'s ``chi2_terms``: ``(d - d_r)^T (k_chi2 F^+ + F_r^+)^+
            (d - d_r)``, 6 degrees of freedom); where they do not (or there is nothing
            to test: fewer than two patches, a term that sees nothing) the start pose is
            returned unsolved, status ``ok`` with the reason in the message.  What it
            catches is the error all patches share, which their scatter cannot show.
            Needs ``weighting=noise`` and the reprojection term.
            ``JointResult.info["guard"]`` holds the test.
        guard_chi2: the largest ``chi2_terms`` the ``terms`` guard accepts (default
            12.59, the 95% point of chi-square on 6 degrees of freedom).
    """

    iters: int = 200
    lr: float = 1e-2
    lr_decay: float = 0.8
    lr_decay_steps: float = 100.0
    lambda_photo: float = 1000.0
    robust: str = "none"
    robust_scale_px: float = 4.0
    emit_every: int = 1
    reprojection: bool = True
    returned: str = "final"
    solver: str = "adam"
    weighting: str = "paper"
    robust_photo: str = "none"
    robust_photo_scale: float = 3.0
    photo_student_nu: float = 5.0
    sigma_px_min: float = 0.25
    sigma_photo_min: float = 0.005
    affine_brightness: bool = False
    brightness: str = "none"
    lm_damping: float = 1e-3
    lm_step_tol: float = 1e-10
    lm_cost_tol: float = 1e-10
    lm_gain_tol: float = 0.0
    lm_damping_rule: str = "marquardt"
    lm_jacobian: str = "auto"
    lm_fd_step: float = 1e-6
    lm_fd_schedule: tuple[float, ...] = ()
    lm_accept: str = "exact"
    blur_sigmas: tuple[float, ...] = ()
    query_blur_px: float = 0.0
    query_blur_match: tuple[float, ...] = ()
    query_prefilter: float = 0.0
    photo_weight: str = "mean"
    photo_weight_passes: int = 2
    guard: str = "none"
    guard_chi2: float = 12.59

    def __post_init__(self) -> None:
        checks = [
            ("iters", isinstance(self.iters, (int, np.integer)) and self.iters >= 0, "an integer >= 0"),
            ("lr", math.isfinite(self.lr) and self.lr > 0, "a finite number > 0"),
            ("lr_decay", 0 < self.lr_decay <= 1, "in (0, 1]"),
            ("lr_decay_steps", math.isfinite(self.lr_decay_steps) and self.lr_decay_steps > 0, "a finite number > 0"),
            ("lambda_photo", math.isfinite(self.lambda_photo) and self.lambda_photo >= 0, "a finite number >= 0"),
            ("robust", self.robust in ROBUST_LOSSES, f"one of {', '.join(ROBUST_LOSSES)}"),
            ("robust_scale_px", math.isfinite(self.robust_scale_px) and self.robust_scale_px > 0, "a finite number > 0"),
            ("emit_every", isinstance(self.emit_every, (int, np.integer)) and self.emit_every >= 1, "an integer >= 1"),
            ("reprojection", isinstance(self.reprojection, (bool, np.bool_)), "True or False"),
            ("returned", self.returned in RETURNED, f"one of {', '.join(RETURNED)}"),
            ("solver", self.solver in available_solvers(), f"one of {', '.join(available_solvers())}"),
            ("weighting", self.weighting in WEIGHTINGS, f"one of {', '.join(WEIGHTINGS)}"),
            ("robust_photo", self.robust_photo in PHOTO_ROBUST, f"one of {', '.join(PHOTO_ROBUST)}"),
            ("photo_student_nu", math.isfinite(self.photo_student_nu) and self.photo_student_nu > 0,
             "a finite number > 0"),
            ("robust_photo_scale", math.isfinite(self.robust_photo_scale) and self.robust_photo_scale > 0,
             "a finite number > 0"),
            ("sigma_px_min", math.isfinite(self.sigma_px_min) and self.sigma_px_min > 0, "a finite number > 0"),
            ("sigma_photo_min", math.isfinite(self.sigma_photo_min) and self.sigma_photo_min > 0,
             "a finite number > 0"),
            ("affine_brightness", isinstance(self.affine_brightness, (bool, np.bool_)), "True or False"),
            ("brightness", self.brightness in BRIGHTNESS_MODELS, f"one of {', '.join(BRIGHTNESS_MODELS)}"),
            ("lm_damping", math.isfinite(self.lm_damping) and self.lm_damping > 0, "a finite number > 0"),
            ("lm_step_tol", math.isfinite(self.lm_step_tol) and self.lm_step_tol >= 0, "a finite number >= 0"),
            ("lm_cost_tol", math.isfinite(self.lm_cost_tol) and self.lm_cost_tol >= 0, "a finite number >= 0"),
            ("lm_gain_tol", math.isfinite(self.lm_gain_tol) and self.lm_gain_tol >= 0, "a finite number >= 0"),
            ("lm_damping_rule", self.lm_damping_rule in DAMPING_RULES, f"one of {', '.join(DAMPING_RULES)}"),
            ("lm_jacobian", self.lm_jacobian in ("auto", *JACOBIAN_METHODS, "secant"),
             f"one of auto, {', '.join(JACOBIAN_METHODS)}, secant"),
            ("lm_fd_step", valid_fd_step(self.lm_fd_step), "a finite number in (0, 0.1] (rad / m of the twist)"),
            # each stage is a whole LM solve: 10000 of them ran for minutes (session 15's probe)
            ("lm_fd_schedule", isinstance(self.lm_fd_schedule, tuple) and len(self.lm_fd_schedule) <= FD_SCHEDULE_MAX
             and all(valid_fd_step(h) for h in self.lm_fd_schedule),
             f"a tuple of at most {FD_SCHEDULE_MAX} finite numbers in (0, 0.1] (rad / m of the twist, coarse to "
             f"fine; the studies used up to 3)"),
            ("lm_accept", self.lm_accept in LM_ACCEPT, f"one of {', '.join(LM_ACCEPT)}"),
            # (its length is checked before these rows: BLUR_LEVELS_MAX, below)
            ("blur_sigmas", isinstance(self.blur_sigmas, tuple) and all(
                isinstance(b, (int, float, np.integer, np.floating)) and not isinstance(b, (bool, np.bool_))
                and math.isfinite(b) and b >= 0 for b in self.blur_sigmas),
             f"a tuple of at most {BLUR_LEVELS_MAX} finite numbers >= 0 (Gaussian sigmas in pixels, coarse to fine; "
             f"the studies used up to 4)"),
            ("query_blur_px", math.isfinite(self.query_blur_px) and self.query_blur_px >= 0,
             "a finite number >= 0 (pixels)"),
            ("query_blur_match", isinstance(self.query_blur_match, tuple) and all(
                isinstance(b, (int, float, np.integer, np.floating)) and not isinstance(b, (bool, np.bool_))
                and math.isfinite(b) and b >= 0 for b in self.query_blur_match),
             "a tuple of finite numbers >= 0 (candidate Gaussian sigmas in pixels)"),
            ("query_prefilter", isinstance(self.query_prefilter, (int, float, np.integer, np.floating))
             and math.isfinite(self.query_prefilter) and self.query_prefilter >= 0,
             "a finite number >= 0 (Gaussian sigma per grid spacing)"),
            ("photo_weight", self.photo_weight in PHOTO_WEIGHTS, f"one of {', '.join(PHOTO_WEIGHTS)}"),
            ("photo_weight_passes", isinstance(self.photo_weight_passes, (int, np.integer))
             and not isinstance(self.photo_weight_passes, (bool, np.bool_)) and self.photo_weight_passes in (1, 2),
             "1 or 2"),
            ("guard", self.guard in GUARDS, f"one of {', '.join(GUARDS)}"),
            ("guard_chi2", math.isfinite(self.guard_chi2) and self.guard_chi2 > 0, "a finite number > 0"),
        ]
        if isinstance(self.lm_fd_schedule, tuple) and len(self.lm_fd_schedule) > FD_SCHEDULE_MAX:
            # said by its length: check_fields would print all 10000 of them on the one line
            raise ConfigError(f"JointConfig.lm_fd_schedule must be a tuple of at most {FD_SCHEDULE_MAX} finite numbers "
                              f"(secant stages, each a whole solve; the studies used up to 3), got "
                              f"{len(self.lm_fd_schedule)}")
        if isinstance(self.blur_sigmas, tuple) and len(self.blur_sigmas) > BLUR_LEVELS_MAX:
            # each level is a whole solve, as each secant stage is; said by its length, as lm_fd_schedule's
            raise ConfigError(f"JointConfig.blur_sigmas must be a tuple of at most {BLUR_LEVELS_MAX} finite numbers "
                              f"(coarse-to-fine levels, each a whole solve; the studies used up to 4), got "
                              f"{len(self.blur_sigmas)}")
        check_fields(self, checks)
        if self.robust_photo == "student-t" and self.weighting != "noise":
            raise ConfigError(f"JointConfig: robust_photo=student-t scales its kernel by the estimated colour noise "
                              f"and needs weighting=noise, got weighting={self.weighting}")
        if self.guard != "none" and (self.weighting != "noise" or not self.reprojection):
            raise ConfigError(f"JointConfig: guard={self.guard} tests the photometric term against the keypoints "
                              f"under the noise model and needs weighting=noise and reprojection=true, got "
                              f"weighting={self.weighting}, reprojection={self.reprojection}")
        if self.query_prefilter > 0 and self.query_blur_match:
            raise ConfigError("JointConfig: query_prefilter and query_blur_match both choose each patch's query "
                              "blur; set one of them")
        if self.photo_weight != "mean" and self.weighting != "noise":
            raise ConfigError(f"JointConfig: photo_weight={self.photo_weight} calibrates the noise model's "
                              f"photometric term and needs weighting=noise, got weighting={self.weighting}")
        if not self.reprojection and self.lambda_photo == 0:
            raise ConfigError("JointConfig: reprojection=False with lambda_photo=0 leaves no loss term to optimise")
        if self.lm_accept == "smoothed" and self.lm_jacobian != "secant" and not self.lm_fd_schedule:
            raise ConfigError(f"JointConfig: lm_accept=smoothed averages the cost over a secant's stencil and needs "
                              f"lm_jacobian=secant or lm_fd_schedule, got lm_jacobian={self.lm_jacobian} and no "
                              f"schedule")
        if self.affine_brightness and self.brightness not in ("none", "patch"):
            raise ConfigError(f"JointConfig: affine_brightness=True is brightness=patch and contradicts "
                              f"brightness={self.brightness}; set one of them")

    @property
    def brightness_model(self) -> str:
        """The brightness model in effect: ``"patch"`` under ``affine_brightness``, else ``brightness``."""
        return "patch" if self.affine_brightness else self.brightness

    # preset(name, **overrides) (Config): ``paper-real`` (default settings; also
    # ``paper``), ``paper-synthetic`` or ``noise`` (LM on the noise-model objective).
    PRESETS = _PRESETS
    PRESET_KIND = "joint-optimisation"


FD_STEP_MAX = 0.1  # rad / m of the twist: the largest secant step (a Nerfel's sphere is 0.3 m)
FD_SCHEDULE_MAX = 8  # secant stages before the solve (JointConfig.lm_fd_schedule): docs/results.md used 1-3
BLUR_LEVELS_MAX = 8  # coarse-to-fine levels (JointConfig.blur_sigmas), each a whole solve: the studies used 1-4


def valid_fd_step(h) -> bool:
    """``h`` is a secant step: a finite real number in ``(0, FD_STEP_MAX]`` (no bool), as
    ``JointConfig.lm_fd_step`` / ``lm_fd_schedule``, ``term_blocks``' ``fd_step`` and the
    commands' ``--fd-step`` options take it."""
    return (isinstance(h, (int, float, np.integer, np.floating)) and not isinstance(h, (bool, np.bool_))
            and math.isfinite(h) and 0 < h <= FD_STEP_MAX)


def _blur_query(image: Tensor,  # [3, H, W] float64
                sigma: float) -> Tensor:
    """``image`` blurred by a Gaussian of ``sigma`` px (``JointConfig.query_blur_px``; 0: as given)."""
    if sigma <= 0:
        return image
    from nerfels.solve.blur import blur_rgb

    out = blur_rgb(image.permute(1, 2, 0).numpy(), sigma)
    return torch.from_numpy(np.ascontiguousarray(out.transpose(2, 0, 1)))


@dataclass(frozen=True, eq=False)
class JointResult:
    """Outcome of ``refine_pose``.

    Attributes:
        T_query_ref: the refined pose ``[4, 4]`` (always finite and rigid).
        T_query_ref_init: the initial (PnP) pose ``[4, 4]``.
        status: ``"ok"``, or ``"fallback"`` when a non-finite value stopped the run and
            the best finite iterate was returned.
        message: why a fallback happened (empty when ok).
        iterations: solver updates performed (LM: iterations, accepted or rejected).
        returned_step: the step whose pose is returned (``iterations`` when ok).
        best_step: the step with the lowest total loss.
        history: ``{"reprojection", "photometric", "total": [n_steps] float64,
            "lr": [iterations] float64}``; ``n_steps = iterations + 1`` evaluations
            (the last possibly non-finite when the run stopped).
        seconds: wall time.
        info: solver details (JSON-ready): ``solver``, ``weighting``, and where they
            apply ``sigma_px`` / ``sigma_photo`` (the noise model's scales) with
            ``sigma_px_source`` (``"start"``: estimated there; ``"given"``), ``jacobian``
            (how the LM photometric Jacobian was computed), ``rejected`` (LM steps).
    """

    T_query_ref: np.ndarray  # [4, 4]
    T_query_ref_init: np.ndarray  # [4, 4]
    status: str
    message: str
    iterations: int
    returned_step: int
    best_step: int
    history: dict[str, np.ndarray]
    seconds: float
    info: dict = dataclasses.field(default_factory=dict)

    def losses_at(self, step: int) -> dict[str, float]:
        return {k: float(self.history[k][step]) for k in LOSS_TERMS}

    @property
    def loss_initial(self) -> dict[str, float]:
        return self.losses_at(0)

    @property
    def loss_final(self) -> dict[str, float]:
        """Loss terms of the returned pose."""
        return self.losses_at(self.returned_step)

    def summary(self) -> dict:
        """JSON-ready numbers (for ``StageEnd.result`` and method extras)."""
        return {
            "status": self.status, "message": self.message, "iterations": self.iterations,
            "returned_step": self.returned_step, "best_step": self.best_step,
            "loss_initial": self.loss_initial, "loss_final": self.loss_final, "seconds": self.seconds,
            **self.info,
        }


@dataclass(frozen=True, eq=False)
class LossTerms:
    """One evaluation of the loss (tensors keep the autograd graph).

    ``total``, ``reprojection``, ``photometric`` are scalars; ``reprojection_px [M]``
    the per-keypoint pixel errors; ``patch_mse [P]`` and ``patch_counts [P]`` the
    per-patch mean squared colour error and sample counts; ``prediction`` and
    ``observed [P, S, 3]`` the patch model's output and the query samples (None
    without a patch model); ``costs`` the two terms of ``total`` after the weighting
    (``(reprojection, photometric)`` scalars summing to ``total``: under ``noise``
    divided by the noise scales, the photometric one times ``lambda_photo``);
    ``brightness [P, 2]`` the per-patch (gain, bias) of ``affine_brightness`` (else None);
    ``frame_brightness [C, 2]`` the shared (gain, bias) of ``brightness=frame`` (C = 1) or
    ``frame-rgb`` (C = 3, per channel) (else None).
    """

    total: Tensor
    reprojection: Tensor
    photometric: Tensor
    reprojection_px: Tensor  # [M]
    patch_mse: Tensor | None  # [P]
    patch_counts: Tensor | None  # [P]
    prediction: PatchPrediction | None
    observed: Tensor | None  # [P, S, 3]
    costs: tuple[Tensor, Tensor] | None = None
    brightness: Tensor | None = None  # [P, 2]
    frame_brightness: Tensor | None = None  # [C, 2]


class JointOptimizer(Problem):
    """The joint objective of Eq. 3 as a ``solve.problem.Problem``, run by the solver
    ``config.solver`` names (``solve.problem.make_solver``: Adam on the left twist of the
    start pose, Levenberg-Marquardt on the residual blocks, or a registered one), one
    update per ``step()``.

    Args:
        T_init: initial pose ``[4, 4]`` (numpy or torch), finite and rigid.
        points_ref: PnP-inlier 3D points ``[M, 3]`` in the reference camera (metres).
        xy_query: their query keypoints ``[M, 2]`` (pixels).
        camera: the query camera.
        query_image: ``[3, H, W]`` float in ``[0, 1]`` (``patches.image_tensor``).
        patch_model: a ``PatchModel``, or None for reprojection only.
        config: a ``JointConfig``.
        observers: receive the stage's events (``nerfels.solve.events``).
        stage: the stage name in the events.
        level_inputs: for ``config.blur_sigmas`` with a patch model: ``sigma ->
            (query_image [3, H, W], patch_model)`` on both images blurred by ``sigma``
            pixels (``nerfels.solve.blur.blur_rgb``), called once per level with
            ``sigma > 0`` when the level begins.
        sigma_px: under ``weighting=noise``, the reprojection noise scale (px) to use on
            every level, e.g. ``reprojection_sigma`` at the PnP solution (a property of
            the keypoints: at a perturbed start the residuals are the perturbation);
            None (default): estimated at the start pose and at each level's start.
    """

    def __init__(self, T_init, points_ref: np.ndarray, xy_query: np.ndarray, camera: PinholeCamera,
                 query_image: Tensor | None, patch_model: PatchModel | None, config: JointConfig = JointConfig(),
                 observers: Sequence[Any] = (), stage: str = "refine",
                 level_inputs: Callable[[float], tuple[Tensor, PatchModel]] | None = None,
                 sigma_px: float | None = None):
        T0 = np.asarray(T_init.detach().cpu() if isinstance(T_init, Tensor) else T_init, dtype=np.float64)
        ok, why = is_rigid(T0, tol=1e-6)
        if not ok:
            raise ValueError(f"refine_pose: T_init must be a finite rigid 4x4 transform: {why}")
        X = np.asarray(points_ref, dtype=np.float64)
        xy = np.asarray(xy_query, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != 3 or xy.shape != (len(X), 2):
            raise ValueError(f"refine_pose: need points_ref [M, 3] and xy_query [M, 2], got {X.shape} and {xy.shape}")
        if not (np.isfinite(X).all() and np.isfinite(xy).all()):
            raise ValueError("refine_pose: points_ref and xy_query must be finite")
        if patch_model is None and not config.reprojection:
            raise ValueError("refine_pose: reprojection=False (photometric only) needs a patch model")
        if patch_model is not None:
            if query_image is None or query_image.ndim != 3 or query_image.shape[0] != 3:
                raise ValueError(f"refine_pose: query_image must be [3, H, W], got "
                                 f"{None if query_image is None else tuple(query_image.shape)}")
            if tuple(query_image.shape[1:]) != (camera.height, camera.width):
                raise ValueError(f"refine_pose: query_image is {tuple(query_image.shape[1:])} (H, W) but the camera "
                                 f"is {camera.height}x{camera.width}")
        if sigma_px is not None and not (math.isfinite(sigma_px) and sigma_px > 0):
            raise ValueError(f"refine_pose: sigma_px must be a finite number > 0 (px) or None, got {sigma_px!r}")
        self._sigma_px_given = None if sigma_px is None else float(sigma_px)
        if patch_model is not None and level_inputs is None and any(b > 0 for b in config.blur_sigmas):
            raise ConfigError("JointConfig.blur_sigmas: blurred levels need level_inputs (the query image and the "
                              "patch model on blurred images); this patch model cannot be rebuilt blurred")
        self.config = config
        self.camera = camera
        self.patch_model = patch_model
        self.query_image = None if query_image is None else _blur_query(query_image.to(torch.float64),
                                                                          config.query_blur_px)
        self.stage = stage
        self.T_init = torch.from_numpy(T0)
        self.points = torch.from_numpy(X)
        self.xy = torch.from_numpy(xy)
        self.xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)  # a gradient solver's twist on _T
        self._T = self.T_init  # the current pose (a gradient solver: the level's start pose)
        self._solver = make_solver(config.solver, config)
        self._second_order = self._solver.needs == "jacobian"
        self._jacobian_how = ""
        self._jacobian_asked = None if config.lm_jacobian in ("auto", "secant") else config.lm_jacobian
        self._secant = float(config.lm_fd_step) if config.lm_jacobian == "secant" else None
        # lm_accept=smoothed: LM's cost is the mean over the secant's stencil (_smoothed_terms)
        self._smoothed = self._secant is not None and self._second_order and config.lm_accept == "smoothed"
        # Per-patch matched query blur (JointConfig.query_blur_match): the query blurred by
        # each candidate, and each patch's choice (an index into them); None: off.
        self._blur_stack: list[Tensor] | None = None
        self._patch_blur: Tensor | None = None  # [P] long
        self._blur_log: list[list[float]] = []
        self.sigma_px = self.sigma_photo = 1.0
        # photo_weight (solve.calibration): the variance inflation of the photometric term
        self.photo_inflation = 1.0
        self._calibration_log: list[dict] = []
        self._calibrated = config.weighting == "noise" and config.photo_weight != "mean" and patch_model is not None
        # robust_photo=student-t: sigma_photo re-estimated at every linearisation point
        self._rescale_photo = config.robust_photo == "student-t" and patch_model is not None
        self._photo_at: tuple | None = None  # (T, e [K, 3], valid [K]) of the last photometric evaluation
        self._photo_sigma_updates = 0
        self._passes_left = 0
        # Coarse-to-fine levels (module docstring): the images as given, the current level.
        self._levels = tuple(float(b) for b in config.blur_sigmas)
        self._level_inputs = level_inputs
        self._given = (self.query_image, patch_model)
        self.level = 0
        self._level_start = 0  # the step the current level began at
        self._level_log: list[dict] = []
        if self._levels:
            self._set_level_images(0)
        self._match_query_blur(self.T_init)
        if config.weighting == "noise":
            self.sigma_px, self.sigma_photo = self._noise_scales(self.T_init)
        if self._levels:
            self._log_level(0)
        self._accepted: bool | None = None  # a second-order solver: whether the last step was kept
        if self._calibrated:
            self._calibrate(self.T_init, "start")
        # JointConfig.guard: the test at the start; a refusal returns the start unsolved
        self._guard = self._guard_test(self.T_init) if config.guard != "none" and patch_model is not None else None
        self.emitter = Emitter(observers, int(config.emit_every))
        lm_keys = ("damping", "accepted") if self._second_order else ()
        level_keys = ("level",) if self._levels else ()
        smooth_keys = ("smoothed",) if self._smoothed else ()
        self.history: dict[str, list[float]] = {k: [] for k in (*LOSS_TERMS, "lr", *lm_keys, *level_keys,
                                                                *smooth_keys)}
        self._best = (math.inf, 0, T0.copy())  # (total, step, pose)
        self._frame_brightness: list | None = None  # brightness=frame|frame-rgb: the last evaluation's fit
        self._result: JointResult | None = None
        self._t0 = time.perf_counter()
        # A gradient solver runs iters updates over all levels (each level its share,
        # ``_gradient_level``); a second-order one up to iters per level.
        refused = self._guard is not None and not self._guard["accepted"]
        if refused:
            self._passes_left = 0
        # A refusal evaluates the start once and stops (on one level; coarse to fine runs,
        # and result() returns the start)
        self._run = Minimisation(self, self._solver, Stop(0 if refused and not self._levels else int(config.iters)),
                                 self.emitter)
        if self.emitter.active:
            info = {"n_points": len(X), "n_patches": 0 if patch_model is None else int(patch_model.n_patches),
                    "patch_shape": None if patch_model is None else list(patch_model.patch_shape),
                    "image_size": [camera.width, camera.height]}
            cfg = {"joint": config.to_dict(), "patch_model": None if patch_model is None else patch_model.config()}
            self.emitter.emit(StageStart(stage=stage, config=cfg, T_query_ref=T0.copy(), info=info))

    # -- the loss -----------------------------------------------------------------------

    def pose(self) -> Tensor:
        """Current ``T_query_ref [4, 4]`` (differentiable in ``xi`` under a gradient solver)."""
        if self._second_order:
            return self._T
        return se3_exp(self.xi) @ self._T

    @property
    def step_index(self) -> int:
        """The next step to evaluate."""
        return self._run.k

    # -- coarse-to-fine levels (module docstring) -------------------------------------------

    def _set_level_images(self, level: int) -> None:
        """Point the loss at level ``level``'s query image and patch model."""
        sigma = self._levels[level]
        self.query_image, self.patch_model = self._given
        self._jacobian_how = ""  # another patch model: patch_jacobian finds out again
        if sigma > 0 and self.patch_model is not None:  # without patches no term sees the images
            image, model = self._level_inputs(sigma)
            image = image.to(torch.float64)
            if tuple(image.shape) != tuple(self._given[0].shape):
                raise ValueError(f"refine_pose: level_inputs({sigma}) gave a query image of shape "
                                 f"{tuple(image.shape)}, expected {tuple(self._given[0].shape)}")
            self.query_image, self.patch_model = _blur_query(image, self.config.query_blur_px), model

    def _log_level(self, level: int) -> None:
        entry = {"sigma": self._levels[level], "start_step": self._level_start}
        if self.config.weighting == "noise":
            entry.update(sigma_px=self.sigma_px, sigma_photo=self.sigma_photo)
        self._level_log.append(entry)

    def _enter_level(self, level: int, run: Minimisation) -> None:
        """Begin level ``level`` at the current pose: its images, a fresh solver state
        (``run.restart``), the noise scales re-estimated there, the best iterate forgotten
        (other objective)."""
        cfg = self.config
        T = self.pose().detach().clone()
        k = run.k
        self.level, self._level_start = level, k
        self._set_level_images(level)
        self._T = T
        self.xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
        self._accepted = None
        self._match_query_blur(T)
        if cfg.weighting == "noise":
            self.sigma_px, self.sigma_photo = self._noise_scales(T)
        if self._calibrated:
            self._calibrate(T, f"level {level}")
        self._best = (math.inf, k, T.numpy().copy())
        self._log_level(level)
        # a gradient solver: the updates left of the run's iters; a second-order one: iters more
        run.restart(None if self._second_order else Stop(int(cfg.iters) - k))

    def _calibrate(self, T: Tensor, where: str) -> float:
        """Estimate the photometric term's variance inflation at ``T``
        (``JointConfig.photo_weight``, ``solve.calibration``), use it, log it; the estimate."""
        from nerfels.solve.calibration import photo_calibration

        c = photo_calibration(self, T)
        k = c.inflation(self.config.photo_weight)
        self.photo_inflation = k
        self._calibration_log.append({"at": where, "step": self._run.k if hasattr(self, "_run") else 0,
                                      "inflation": k, "used": True, "sigma_photo": self.sigma_photo, **c.to_dict(),
                                      # the calibrated per-sample weight over the mean's (lambda cancels)
                                      "weight_vs_mean": c.n_samples / (max(c.n_keypoints, 1) * k)})
        self._passes_left = int(self.config.photo_weight_passes) - 1
        return k

    def _guard_test(self, T: Tensor) -> dict[str, Any]:
        """``JointConfig.guard="terms"`` at ``T`` (the start): the terms' disagreement
        ``chi2_terms`` (``solve.calibration``; the start's calibration when
        ``photo_weight`` made one) against ``guard_chi2``."""
        if self._calibration_log:
            c = self._calibration_log[0]
            chi2_terms, k_chi2, tested = c["chi2_terms"], c["k_chi2"], c["tested"]
        else:
            from nerfels.solve.calibration import photo_calibration

            cal = photo_calibration(self, T)
            chi2_terms, k_chi2, tested = cal.chi2_terms, cal.k_chi2, cal.tested
        chi2_terms = float(chi2_terms)
        limit = float(self.config.guard_chi2)
        ok = bool(tested) and math.isfinite(chi2_terms) and chi2_terms <= limit
        if ok:
            why = ""
        elif not (tested and math.isfinite(chi2_terms)):
            why = "the guard had nothing to test (fewer than two patches, or a term that sees nothing)"
        else:
            why = (f"the photometric and reprojection terms disagree at the start (chi2_terms {chi2_terms:.4g} > "
                   f"guard_chi2 {limit:g})")
        return {"rule": self.config.guard, "chi2_terms": chi2_terms, "k_chi2": float(k_chi2), "tested": bool(tested),
                "threshold": limit, "accepted": ok, "reason": why}

    def _recalibrate(self, run: Minimisation) -> None:
        """The second pass (``photo_weight_passes``): the noise scales and the inflation
        again at the pose the solve ended at (a start far off inflates the colour scale
        and scatters the patches); when the photometric weight ``1 / (sigma_photo^2 k)``
        changed by more than 10%, the run goes on from there with them (a fresh solver
        state; another objective, so the best iterate is forgotten), else it ends as it was."""
        T = self.pose().detach().clone()
        before = (self.sigma_px, self.sigma_photo, self.photo_inflation)
        self.sigma_px, self.sigma_photo = self._noise_scales(T)
        k = self._calibrate(T, "first solve")
        self._passes_left = 0
        ratio = (before[1] ** 2 * before[2]) / (self.sigma_photo**2 * k)
        self._calibration_log[-1]["used"] = used = abs(ratio - 1.0) > 0.1
        if used:
            self._T = T
            self._accepted = None
            self._best = (math.inf, run.k, T.numpy().copy())
            run.restart()
        else:  # the objective the run converged on stays
            self.sigma_px, self.sigma_photo, self.photo_inflation = before

    def _gradient_level(self, k: int) -> int:
        """The level of a gradient solver's step ``k``: level ``l`` ends after update
        ``round(iters (l + 1) / L)``."""
        L, level = len(self._levels), self.level
        while level < L - 1 and k >= round(self.config.iters * (level + 1) / L):
            level += 1
        return level

    def _noise_scales(self, T: Tensor) -> tuple[float, float]:
        """``(sigma_px, sigma_photo)``: 1.4826 MAD of the reprojection and colour residual
        components at ``T`` (the start), floored; ``sigma_px`` the given one if any."""
        cfg = self.config
        sigma_px = self._sigma_px_given
        if sigma_px is None:
            sigma_px = reprojection_sigma(T, self.points, self.xy, self.camera, cfg.sigma_px_min)
        with torch.no_grad():
            sigma_photo = cfg.sigma_photo_min
            if self.patch_model is not None:
                e, mask, _, _ = self._colour_residuals(self._predict(T))
                sigma_photo = self._photo_sigma(e[mask])
        return sigma_px, sigma_photo

    def _photo_sigma(self, e: Tensor) -> float:  # e [K, 3] the colour residuals of the samples
        """``sigma_photo`` of colour residuals: 1.4826 MAD of the components, or under
        ``robust_photo="student-t"`` the Student-t scale (``solve.lm.student_sigma``)."""
        cfg = self.config
        if cfg.robust_photo == "student-t":
            return student_sigma(e, cfg.photo_student_nu, cfg.sigma_photo_min)
        return robust_sigma(e, cfg.sigma_photo_min)

    def _photo_kernel(self) -> tuple[str, float]:
        """``(kind, scale)`` of the photometric block's kernel under ``weighting=noise``."""
        cfg = self.config
        if cfg.robust_photo == "student-t":
            return "cauchy", math.sqrt(cfg.photo_student_nu) * self.sigma_photo
        return cfg.robust_photo, cfg.robust_photo_scale * self.sigma_photo

    def _predict(self, T: Tensor) -> PatchPrediction:
        """The patch model's prediction at ``T``; under a second-order solver whose
        Jacobian comes from ``predict_with_jacobian`` (the Nerfels), rendered by
        ``predict_retaining`` (the same values), so that the Jacobian asked next at the
        same pose -- the first step's at the noise scales' pose, the next step's at an
        accepted trial -- reuses the render (docs/results.md §3.26)."""
        model = self.patch_model
        how = self._jacobian_how or self._jacobian_asked
        if (self._second_order and self._secant is None and how in (None, "reverse-per-ray") and not T.requires_grad
                and hasattr(model, "predict_retaining") and hasattr(model, "predict_with_jacobian")):
            return model.predict_retaining(T)
        return model.predict(T)

    def _match_query_blur(self, T: Tensor) -> None:
        """``JointConfig.query_blur_match``: blur the current query image by each candidate
        and give each patch the candidate whose samples minimise its mean squared colour
        residual (after the affine brightness when on) at ``T``; ties go to the smaller blur."""
        sigmas = self.config.query_blur_match
        self._blur_stack = self._patch_blur = None
        if self.config.query_prefilter > 0 and self.patch_model is not None:
            from nerfels.solve.fidelity import blurred_stack, prefilter_sigmas

            uv = getattr(self.patch_model, "uv", None)
            if uv is None:  # a model that chooses its pixels at its first prediction
                with torch.no_grad():
                    uv = self.patch_model.predict(T).uv
            per_patch = prefilter_sigmas(uv, self.patch_model.patch_shape, float(self.config.query_prefilter))
            stack = blurred_stack(self.query_image, per_patch)
            keys = sorted(stack)
            self._blur_stack = [stack[k] for k in keys]
            self._patch_blur = torch.as_tensor([keys.index(float(s)) for s in per_patch], dtype=torch.long)
            self._blur_log.append([float(s) for s in per_patch])
            return
        if not sigmas or self.patch_model is None:
            return
        stack = [_blur_query(self.query_image, float(s)) for s in sigmas]
        P = int(self.patch_model.n_patches)
        with torch.no_grad():
            pred = self.patch_model.predict(T)
            mse = []
            self._blur_stack = stack
            for k in range(len(stack)):
                self._patch_blur = torch.full((P,), k, dtype=torch.long)
                e, mask, _, _ = self._colour_residuals(pred)
                e2 = torch.where(mask, (e**2).sum(-1), torch.zeros((), dtype=e.dtype)).sum(-1)
                mse.append(torch.where(mask.sum(-1) > 0, e2 / mask.sum(-1).clamp(min=1), torch.inf))
            self._patch_blur = torch.stack(mse, 0).argmin(0)  # [P]; argmin keeps the first of ties
        self._blur_log.append([float(sigmas[k]) for k in self._patch_blur.tolist()])

    def _sample_query(self, uv: Tensor) -> tuple[Tensor, Tensor]:  # uv [P, S, 2]
        """``sample_bilinear`` of the query at the patches' ``uv``, each patch from its own
        matched blur (``query_blur_match``)."""
        if self._blur_stack is None:
            return sample_bilinear(self.query_image, uv)
        rows, observed, inside = [], [], []
        for k in self._patch_blur.unique().tolist():
            sel = (self._patch_blur == k).nonzero()[:, 0]
            o, i = sample_bilinear(self._blur_stack[k], uv[sel])
            rows.append(sel), observed.append(o), inside.append(i)
        back = torch.argsort(torch.cat(rows))  # the patches' own order again
        return torch.cat(observed)[back], torch.cat(inside)[back]

    def _query_derivative(self, uv: Tensor) -> tuple[Tensor, Tensor]:  # uv [P, S, 2]
        """``bilinear_derivative`` of the query at ``uv``, per patch as ``_sample_query``."""
        if self._blur_stack is None:
            return bilinear_derivative(self.query_image, uv)
        du = torch.zeros(*uv.shape[:-1], 3, dtype=torch.float64)
        dv = torch.zeros_like(du)
        for k in self._patch_blur.unique().tolist():
            sel = self._patch_blur == k
            du[sel], dv[sel] = bilinear_derivative(self._blur_stack[k], uv[sel])
        return du, dv

    def _colour_residuals(self, pred: PatchPrediction) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
        """``(e [P, S, 3], mask [P, S], observed [P, S, 3], brightness)``: predicted minus
        observed colours after the brightness model (``JointConfig.brightness``), with its
        (gain, bias): ``[P, 2]`` per patch, ``[1, 2]`` / ``[3, 2]`` (channels) shared by the
        frame, None without one."""
        observed, inside = self._sample_query(pred.uv)  # [P, S, 3], [P, S]
        mask = pred.mask & inside
        colour = pred.colour.expand_as(observed)
        model = self.config.brightness_model
        if model == "none":
            return colour - observed, mask, observed, None
        if model == "patch":
            gain, bias = affine_brightness(colour.detach(), observed.detach(), mask)  # [P], [P]
            colour = gain[:, None, None] * colour + bias[:, None, None]
            return colour - observed, mask, observed, torch.stack([gain, bias], -1)
        gain, bias = frame_brightness(colour.detach(), observed.detach(), mask, per_channel=model == "frame-rgb")
        colour = gain * colour + bias  # [C] broadcast over the channels (C = 1 or 3)
        return colour - observed, mask, observed, torch.stack([gain, bias], -1)  # [C, 2]

    def term_blocks(self, T: Tensor,  # [4, 4]
                    jacobian: bool = True, fd_step: float | None = None) -> dict[str, ResidualBlock]:
        """``{"reprojection": block, "photometric": block}`` (the latter with a patch model):
        each term's ``ResidualBlock`` at ``T`` as the cost weighs it (noise scales,
        ``lambda_photo``, kernels, affine brightness), Jacobians in the left twist when
        ``jacobian``.  The reprojection block is there under ``reprojection=False`` too
        (no part of the cost then; ``nerfels.solve.information`` compares the terms).

        ``fd_step=h`` (rad and m of the twist): the Jacobians as secants over ``+-h``
        instead of the configured ones, the slope of each residual over that step: the
        keypoints' projections, and the patch model's colours and the query image sampled
        at its pixels, differenced at ``exp(+-h e_j) T`` (the brightness model's gain and
        bias held at ``T``'s, as in the exact Jacobian).  For a model with fixed query
        pixels (the Nerfels, the splat) it equals ``lm_jacobian="central-differences"`` at
        ``lm_fd_step=h``; for one whose pixels move with the pose (``planar``, ``colour``)
        that one differences the pixels only and keeps the query's local gradient there,
        so it does not smooth the image's roughness, and this one does (docs/results.md
        §3.49).  It is what LM takes under ``lm_jacobian="secant"``.  None: the
        configured Jacobian."""
        if fd_step is not None and not valid_fd_step(fd_step):
            raise ConfigError(f"term_blocks: fd_step must be a number in (0, 0.1] (rad / m of the twist), "
                              f"got {fd_step!r}")
        with torch.no_grad():
            blocks = self._terms(T, jacobian=jacobian, keep_reprojection=True, fd_step=fd_step)[1]
        return dict(zip(("reprojection", "photometric"), blocks))

    def terms_at(self, T: Tensor,  # [4, 4]
                 sigma_photo: float | None = None) -> tuple[LossTerms, dict[str, ResidualBlock]]:
        """``(loss terms, {"reprojection", "photometric": block})`` at ``T``, without Jacobians,
        the colour residuals whitened by ``sigma_photo`` instead of the problem's own scale
        (None: the problem's): the objective a second-order solver held at that scale, evaluated
        at any pose (``nerfels.solve.information.pose_cost``).  Under ``robust_photo=student-t``
        the solver re-estimates its scale at every accepted step, so its final cost is this at
        its final pose and ``JointResult.info["sigma_photo"]``.  The problem's state (its
        scales, its last photometric evaluation) is left as it was."""
        held = (self.sigma_photo, self._photo_at)
        if sigma_photo is not None:
            if not (math.isfinite(sigma_photo) and sigma_photo > 0):
                raise ValueError(f"terms_at: sigma_photo must be a finite number > 0, got {sigma_photo!r}")
            self.sigma_photo = float(sigma_photo)
        try:
            with torch.no_grad():
                T = T.detach().to(torch.float64) if isinstance(T, Tensor) else torch.as_tensor(np.asarray(T, np.float64))
                terms, blocks = self._terms(T, keep_reprojection=True)
        finally:
            self.sigma_photo, self._photo_at = held
        return terms, dict(zip(("reprojection", "photometric"), blocks))

    def noise_scales(self) -> tuple[float, float]:
        """``(sigma_px, sigma_photo)``: under ``weighting=noise`` the scales the cost is
        whitened by; else those the noise model would estimate at ``T_init``."""
        if self.config.weighting == "noise":
            return self.sigma_px, self.sigma_photo
        return self._noise_scales(self.T_init)

    def _terms(self, T: Tensor, jacobian: bool = False, keep_reprojection: bool = False,
               fd_step: float | None = None, pred: PatchPrediction | None = None,
               secant: tuple[Tensor, Tensor | None, Tensor | None] | None = None,
               ) -> tuple[LossTerms, list[ResidualBlock]]:
        """The loss terms at ``T [4, 4]`` under any weighting, and the residual blocks of the
        cost (``ResidualBlock``, with Jacobians in the left twist when ``jacobian``; the
        reprojection block first, kept under ``reprojection=False`` with ``keep_reprojection``;
        ``fd_step``: the Jacobians as secants over that step, ``term_blocks``).
        ``pred``: the patch model's prediction at ``T``, already rendered (without a
        Jacobian); ``secant``: the secant's ``(J_reprojection, J_colour, J_observed)``,
        already differenced over its stencil (``_smoothed_terms``)."""
        cfg = self.config
        noise = cfg.weighting == "noise"
        if fd_step is None:  # lm_jacobian=secant: the solver's own Jacobian is the secant
            fd_step = self._secant
        if jacobian and fd_step is not None:
            uv = self.camera.project(transform_points(T, self.points))[0]
            if secant is not None:
                J_r = secant[0]
            else:
                J_r, = central_differences(lambda Tx: (self.camera.project(transform_points(Tx, self.points))[0],),
                                           T, fd_step)  # [M, 2, 6]
        elif jacobian:
            uv, J_r = reprojection_jacobian(T, self.points, self.camera)  # [M, 2], [M, 2, 6]
        else:
            uv, J_r = self.camera.project(transform_points(T, self.points))[0], None
        r = uv - self.xy  # [M, 2] px
        r2 = (r**2).sum(-1)
        reproj = robust_loss(r2, cfg.robust, cfg.robust_scale_px).sum()
        # noise: the mean over the keypoints of rho(r^2) / sigma_px^2 (duplicates change nothing)
        w_r = 1.0 / (max(len(r), 1) * self.sigma_px**2) if noise else 1.0
        blocks = [ResidualBlock(r, torch.ones(len(r), dtype=torch.bool), w_r, cfg.robust, cfg.robust_scale_px, J_r)]
        if not cfg.reprojection and not keep_reprojection:
            blocks = []
        zero = torch.zeros((), dtype=torch.float64)
        reproj_total = w_r * reproj if cfg.reprojection else zero
        if self.patch_model is None:
            return LossTerms(reproj_total, reproj, zero, torch.sqrt(r2.detach()), None, None, None, None,
                             (reproj_total, zero)), blocks
        how = self._jacobian_how or self._jacobian_asked
        J_c = None
        J_obs = None  # a secant's d observed / d xi [P, S, 3, 6] (term_blocks)
        if jacobian and fd_step is not None:  # a secant (term_blocks): the solver's own choice untouched
            pred = self.patch_model.predict(T)

            def colour_and_observed(Tx: Tensor) -> tuple[Tensor, Tensor]:
                p = self.patch_model.predict(Tx)
                return p.colour, self._sample_query(p.uv)[0]

            if secant is not None:
                J_c, J_obs = secant[1], secant[2]
            else:
                J_c, J_obs = central_differences(colour_and_observed, T, fd_step)  # [P, S, 3, 6] each
            J_uv = torch.zeros(*pred.uv.shape, 6, dtype=torch.float64)  # the pixels' motion is in J_obs
        elif jacobian and how in (None, "reverse-per-ray") and hasattr(self.patch_model, "predict_with_jacobian"):
            # the Nerfels: one render gives the prediction and (reverse mode per ray) its Jacobian
            pred, J_c = self.patch_model.predict_with_jacobian(T.detach())  # [P, S, 3, 6]
            J_uv, self._jacobian_how = torch.zeros(*pred.uv.shape, 6, dtype=torch.float64), "reverse-per-ray"
        elif pred is None:
            pred = self._predict(T)
        e, mask, observed, brightness = self._colour_residuals(pred)  # [P, S, 3], [P, S], [P|C, 2]
        shared = cfg.brightness_model in ("frame", "frame-rgb")
        counts = mask.sum(-1)  # [P]
        n = counts.sum().clamp(min=1)
        if noise and self._calibrated:  # the whitened sum / inflation, on the keypoints' mean's scale
            w_p, norm_p = cfg.lambda_photo / (max(len(r), 1) * self.sigma_photo**2 * self.photo_inflation), 1.0
            kind_p, scale_p = self._photo_kernel()
        elif noise:  # the mean over the samples of rho(|e|^2 / sigma^2), kernel scale in sigma units
            w_p, norm_p = cfg.lambda_photo / (float(n) * self.sigma_photo**2), 1.0
            kind_p, scale_p = self._photo_kernel()
        else:  # lambda_photo times the mean over the samples (Eq. 3)
            w_p, norm_p, kind_p, scale_p = cfg.lambda_photo, float(n), cfg.robust_photo, cfg.robust_photo_scale
        J_e = None
        if jacobian:
            if J_c is None:
                J_uv, J_c, self._jacobian_how = patch_jacobian(self.patch_model, T.detach(), cfg.lm_fd_step,
                                                               how=how)  # [P, S, 2|3, 6]
            du, dv = self._query_derivative(pred.uv.detach())  # [P, S, 3] each
            if brightness is None:
                gain = 1.0
            elif shared:  # [C] per channel
                gain = brightness[:, 0, None]
            else:
                gain = brightness[:, 0, None, None, None]  # d e / d colour
            J_e = gain * J_c.expand(*e.shape, 6) - du[..., None] * J_uv[..., 0:1, :] - dv[..., None] * J_uv[..., 1:2, :]
            if J_obs is not None:
                J_e = J_e - J_obs
            if shared:  # Kaufman's variable projection: off the shared brightness' directions
                J_e = project_brightness(J_e, pred.colour.detach().expand_as(e), mask,
                                         per_channel=cfg.brightness_model == "frame-rgb")
            J_e = J_e.reshape(-1, 3, 6)
        photo_block = ResidualBlock(e.reshape(-1, 3), mask.reshape(-1), w_p, kind_p, scale_p, J_e, norm_p)
        self._photo_at = (T, photo_block.r.detach(), photo_block.valid)  # robust_photo=student-t: the scale's data
        blocks.append(photo_block)
        rho = photo_block.rho()  # [P * S]
        photo_cost = photo_block.cost(rho)
        # the mean squared colour error (without the kernel: with none, the kernel's values)
        e2 = (rho if cfg.robust_photo == "none" else torch.where(mask.reshape(-1), (e**2).sum(-1).reshape(-1), zero))
        e2 = e2.reshape(mask.shape)  # [P, S]
        photo = e2.sum() / n
        patch_mse = torch.where(counts > 0, e2.detach().sum(-1) / counts.clamp(min=1), torch.nan)
        total = reproj_total + photo_cost
        return LossTerms(total, reproj, photo, torch.sqrt(r2.detach()), patch_mse, counts, pred, observed,
                         (reproj_total, photo_cost), None if shared else brightness,
                         brightness if shared else None), blocks

    def evaluate(self, T: Tensor) -> LossTerms:
        """The loss terms at ``T [4, 4]``."""
        return self._terms(T)[0]

    def _smoothed_terms(self, T: Tensor) -> tuple[LossTerms, list[ResidualBlock], float]:
        """``lm_accept="smoothed"`` (``JointConfig.lm_accept``): the loss terms at ``T`` and
        its residual blocks with the secant Jacobian over ``h = lm_fd_step``, and the cost
        averaged over the secant's stencil, the 12 poses ``exp(+h e_j) T``, ``exp(-h e_j) T``
        (``j = 0..5``, in that order; each pose's cost as ``evaluate`` gives it, with its own
        brightness fit).  The stencil is rendered once: its renders give both the average
        and the Jacobian, whose arithmetic is ``solve.lm.central_differences``' (so the
        blocks are those of ``lm_accept="exact"`` at ``T``, bit for bit)."""
        pm = self.patch_model
        costs: list[float] = []

        def at(Tx: Tensor) -> tuple[Tensor, ...]:  # one stencil pose: its cost kept, its outputs differenced
            pred = None if pm is None else pm.predict(Tx)
            costs.append(float(self._terms(Tx, pred=pred)[0].total))
            uv = self.camera.project(transform_points(Tx, self.points))[0]
            return (uv,) if pred is None else (uv, pred.colour, self._sample_query(pred.uv)[0])

        J = central_differences(at, T, float(self._secant))
        secant = (J[0], None, None) if pm is None else J
        with torch.no_grad():
            terms, blocks = self._terms(T.detach(), jacobian=True, secant=secant)
        return terms, blocks, sum(costs) / len(costs)

    # -- the run (solve.problem) ------------------------------------------------------------

    def objective(self, k: int, *, last: bool, jacobian: bool) -> Evaluation:
        """The ``Evaluation`` at the current pose: the total, the residual blocks, as data
        ``(terms, values, T [4, 4] numpy)`` and the reason to stop there, if any (a
        non-finite value; photometric only: no photometric samples)."""
        T = self.pose()
        smoothed = None
        if self._smoothed:  # the cost LM accepts on: the stencil's mean (its renders give the Jacobian too)
            terms, blocks, smoothed = self._smoothed_terms(T)
        else:
            terms, blocks = self._terms(T, jacobian=jacobian)
        values = {name: float(getattr(terms, name).detach()) for name in LOSS_TERMS}
        T_np = T.detach().numpy().copy()
        stop = ""
        if not (all(math.isfinite(v) for v in values.values()) and bool(np.isfinite(T_np).all())):
            stop = f"non-finite loss or pose at step {k}"
        elif smoothed is not None and not math.isfinite(smoothed):
            stop = f"non-finite smoothed cost at step {k}"
        elif not self.config.reprojection and int(terms.patch_counts.sum()) == 0:
            # Photometric only: no covered pixel means no loss at all (module docstring).
            stop = (f"no photometric samples at step {k} (photometric only: the patches left the query image "
                    f"or their masks)")
        if smoothed is not None:
            return Evaluation(torch.tensor(smoothed, dtype=torch.float64), blocks, (terms, values, T_np), stop,
                              has_jacobian=True)
        return Evaluation(terms.total, blocks, (terms, values, T_np), stop)

    def parameters(self) -> list[Tensor]:
        return [self.xi]

    def state(self) -> Tensor:
        return self._T

    def restore(self, state: Tensor) -> None:
        self._T = state

    def retract(self, delta: Tensor) -> None:
        self._T = se3_exp(delta) @ self._T

    def begin(self, k: int, run: Minimisation) -> None:
        """Coarse to fine: a gradient solver changes level on schedule, a second-order one
        when a level's run is over (converged or capped) and a finer level is left."""
        if self._passes_left and self._second_order and run.over(k) and (
                not self._levels or self.level == len(self._levels) - 1):
            self._recalibrate(run)
        if not self._levels:
            return
        if not self._second_order:
            level = self._gradient_level(k)
            if level != self.level:
                self._enter_level(level, run)
        elif run.over(k) and self.level < len(self._levels) - 1:
            self._enter_level(self.level + 1, run)

    def record(self, k: int, ev: Evaluation, *, last: bool, reason: str) -> None:
        """History and best iterate of step ``k``'s evaluation."""
        terms, values, T_np = ev.data
        for name, v in values.items():
            self.history[name].append(v)
        if terms.frame_brightness is not None:  # JointResult.info["frame_brightness"]: the last one
            self._frame_brightness = terms.frame_brightness.detach().numpy().tolist()
        if self._levels:
            self.history["level"].append(float(self.level))
        total = values["total"]
        if self._smoothed:  # the best iterate on the cost LM minimises
            total = float(ev.cost)
            self.history["smoothed"].append(total)
        if not reason and total < self._best[0]:
            self._best = (total, k, T_np)

    def stepped(self, k: int, info: StepInfo) -> None:
        if info.failed and not self._second_order:
            return
        self.history["lr"].append(float(info.lr))
        if self._second_order:
            self.history["damping"].append(math.nan if info.damping is None else float(info.damping))
            if not info.failed:  # a solver without acceptance keeps every step
                self._accepted = True if info.accepted is None else bool(info.accepted)
                self.history["accepted"].append(float(self._accepted))
                if self._accepted and self._rescale_photo:
                    self._update_photo_sigma()

    def _update_photo_sigma(self) -> None:
        """``robust_photo="student-t"``: ``sigma_photo`` re-estimated at the new linearisation
        point (the accepted trial's residuals, or a prediction there), before its Jacobian."""
        at = self._photo_at
        if at is None or at[0] is not self._T:
            with torch.no_grad():
                self._terms(self._T)
            at = self._photo_at
        self.sigma_photo = self._photo_sigma(at[1][at[2]])
        self._photo_sigma_updates += 1

    @property
    def done(self) -> bool:
        return self._run.done

    def step(self) -> bool:
        """Evaluate the current pose, report it, and (unless finished) update once.

        Returns False once the run is over (after the final evaluation or a stop on a
        non-finite value); then call ``result()``.
        """
        return self._run.step()

    def event(self, k: int, ev: Evaluation, info: StepInfo | None) -> StepState:
        """Step ``k``'s event, built from what the evaluation already computed (``info``:
        update ``k``; None at the last evaluation: the rate of the last update, the damping
        the next step would use)."""
        terms, values, T_np = ev.data
        if info is None:
            info = self._solver.idle(min(k, max(self.config.iters - 1, 0)))
        patches = codes = None
        pm = self.patch_model
        if pm is not None and self.emitter.wants("patches"):
            pred = terms.prediction
            P, (h, w) = pm.n_patches, pm.patch_shape
            mask = (pred.mask & self._sample_query(pred.uv.detach())[1]).detach()
            rendered = pred.colour.detach().expand_as(terms.observed)
            observed = terms.observed.detach()
            residual = torch.where(mask[..., None], rendered - observed, torch.zeros((), dtype=rendered.dtype))
            patches = PatchImages(
                uv=pred.uv.detach().numpy().reshape(P, h, w, 2).copy(),
                rendered=rendered.numpy().reshape(P, h, w, 3).copy(),
                observed=observed.numpy().reshape(P, h, w, 3).copy(),
                residual=residual.numpy().reshape(P, h, w, 3).copy(),
                mask=mask.numpy().reshape(P, h, w).copy(),
            )
        if pm is not None and self.emitter.wants("codes"):
            c = pm.codes()
            codes = None if c is None else c.detach().cpu().numpy().copy()
        return StepState(
            stage=self.stage, step=k, T_query_ref=T_np, losses=dict(values), lr=float(info.lr),
            reprojection_px=terms.reprojection_px.numpy().copy(),
            patch_losses=None if terms.patch_mse is None else terms.patch_mse.numpy().copy(),
            patch_counts=None if terms.patch_counts is None else terms.patch_counts.numpy().astype(np.int64),
            patches=patches, codes=codes, damping=info.damping,
            accepted=self._accepted if self._second_order else None,
            level=self.level if self._levels else None,
            costs=None if terms.costs is None else {"reprojection": float(terms.costs[0].detach()),
                                                    "photometric": float(terms.costs[1].detach())},
            brightness=None if terms.brightness is None else terms.brightness.detach().numpy().copy(),
            frame_brightness=(None if terms.frame_brightness is None
                              else terms.frame_brightness.detach().numpy().copy()),
        )

    def result(self) -> JointResult:
        """The outcome (runs the remaining steps first if needed; ends the stage)."""
        if self._result is not None:
            return self._result
        while self.step():
            pass
        self._stopped = self._run.stopped
        best_total, best_step, best_T = self._best
        n_steps = len(self.history["total"])
        if self._stopped:
            status = "fallback"
            message = f"{self._stopped}; returned the best finite iterate (step {best_step})"
            T, returned = best_T, best_step
        elif self.config.returned == "best":
            status, message = "ok", ""
            T, returned = best_T, best_step
        else:
            status, message = "ok", ""
            T, returned = self.pose().detach().numpy().copy(), n_steps - 1
        if not np.isfinite(best_total):  # not even the initial pose evaluated finitely (or with samples)
            status, message = "fallback", f"{self._stopped or 'non-finite loss'}; returned the initial pose"
            T, returned = self.T_init.numpy().copy(), 0
        elif len(self._levels) > 1 and not self._stopped:
            # Each level is its own objective, and the best iterate is chosen within the
            # last one: a coarse level may have led where the finest objective is above
            # the start's.  Never return such a pose.
            with torch.no_grad():
                c_start = float(self.evaluate(self.T_init).total)
                c_end = float(self.evaluate(torch.as_tensor(T, dtype=torch.float64)).total)
            if not c_end <= c_start:
                message = (f"coarse to fine ended at a finest-level cost of {c_end:.6g}, above the start's "
                           f"{c_start:.6g}; returned the initial pose")
                T, returned = self.T_init.numpy().copy(), 0
        if self._guard is not None and not self._guard["accepted"] and status == "ok":
            message = f"kept the start: {self._guard['reason']}"
            T, returned = self.T_init.numpy().copy(), 0
        history = {k: np.asarray(v, dtype=np.float64) for k, v in self.history.items()}
        info = self._info()
        if self._smoothed and len(self.history["smoothed"]):  # the stencil's mean cost at the start and the end
            info.update(smoothed_initial=self.history["smoothed"][0],
                        smoothed_final=self.history["smoothed"][min(returned, len(self.history["smoothed"]) - 1)])
        res = JointResult(
            T_query_ref=T, T_query_ref_init=self.T_init.numpy().copy(), status=status, message=message,
            iterations=len(history["lr"]), returned_step=returned, best_step=best_step, history=history,
            seconds=time.perf_counter() - self._t0, info=info,
        )
        if self.emitter.active:
            self.emitter.emit(StageEnd(stage=self.stage, result=res.summary(), T_query_ref=T.copy(),
                                       seconds=res.seconds))
        self._result = res
        return res


    def _info(self) -> dict:
        cfg = self.config
        info: dict[str, Any] = {"solver": cfg.solver, "weighting": cfg.weighting}
        if cfg.weighting == "noise":
            if self._rescale_photo:
                info.update(sigma_photo_updates=self._photo_sigma_updates)
            info.update(sigma_px=self.sigma_px, sigma_photo=self.sigma_photo,
                        sigma_px_source="start" if self._sigma_px_given is None else "given")
        info.update(self._solver.info())
        if self._second_order:
            info.update(jacobian=self._jacobian_how)
            if self._secant is not None:  # a secant LM: the cost its steps were accepted on
                info.update(lm_accept="smoothed" if self._smoothed else "exact")
        if self._levels:
            info.update(levels=[dict(e) for e in self._level_log])
        if self._guard is not None:  # JointConfig.guard: the test at the start
            info.update(guard=dict(self._guard))
        if self._calibration_log:  # photo_weight: each inflation estimate
            info.update(photo_calibration=[dict(e) for e in self._calibration_log])
        if self._frame_brightness is not None:  # the shared (gain, bias) per channel group, last evaluation
            info.update(brightness=cfg.brightness_model, frame_brightness=[list(b) for b in self._frame_brightness])
        if self._blur_log:  # per level, each patch's matched query blur (px)
            info.update(query_blur_match=[list(b) for b in self._blur_log])
        return info


def affine_brightness(colour: Tensor,  # [P, S, 3] predicted
                      observed: Tensor,  # [P, S, 3]
                      mask: Tensor,  # [P, S] bool
                      ) -> tuple[Tensor, Tensor]:
    """Per-patch ``(gain [P], bias [P])`` minimising ``sum_{s in mask} |gain c_s + bias - o_s|^2``
    over the three channels (closed-form linear regression); ``(1, mean(o - c))`` where
    the predicted colours are constant and ``(1, 0)`` for empty patches."""
    m = mask[..., None].expand_as(colour).to(colour.dtype)  # [P, S, 3]
    n = m.sum((1, 2)).clamp(min=1)  # [P]
    mc = (m * colour).sum((1, 2)) / n
    mo = (m * observed).sum((1, 2)) / n
    dc = (colour - mc[:, None, None]) * m
    do = (observed - mo[:, None, None]) * m
    var = (dc * dc).sum((1, 2))
    cov = (dc * do).sum((1, 2))
    flat = var <= 1e-12 * n
    gain = torch.where(flat, torch.ones_like(var), cov / torch.where(flat, torch.ones_like(var), var))
    bias = mo - gain * mc
    return gain, bias


def frame_brightness(colour: Tensor,  # [P, S, 3] predicted
                     observed: Tensor,  # [P, S, 3]
                     mask: Tensor,  # [P, S] bool
                     per_channel: bool = False) -> tuple[Tensor, Tensor]:
    """The frame's shared ``(gain [C], bias [C])`` minimising
    ``sum_{p, s in mask, ch} |gain c + bias - o|^2`` over every patch: one pair over all
    channels (``C = 1``, ``brightness=frame``: exposure) or one per channel (``C = 3``,
    ``per_channel``, ``frame-rgb``: exposure and white balance); ``affine_brightness``'s
    closed form on the patches pooled, with its conventions for flat and empty inputs."""
    P, S, _ = colour.shape
    if per_channel:  # each channel its own "patch" of P * S samples
        return affine_brightness(colour.permute(2, 0, 1).reshape(3, P * S, 1),
                                 observed.permute(2, 0, 1).reshape(3, P * S, 1), mask.reshape(1, P * S).expand(3, -1))
    return affine_brightness(colour.reshape(1, P * S, 3), observed.reshape(1, P * S, 3), mask.reshape(1, P * S))


def project_brightness(J: Tensor,  # [P, S, 3, 6] d e / d xi with the brightness held fixed
                       colour: Tensor,  # [P, S, 3] predicted colours before the brightness
                       mask: Tensor,  # [P, S] bool
                       per_channel: bool = False) -> Tensor:
    """``J`` projected off the shared brightness' directions ``(c, 1)`` over the masked
    samples (per channel under ``per_channel``): Kaufman's variable-projection Jacobian of
    the residual with the frame's (gain, bias) eliminated, ``(I - A (A^T A)^+ A^T) J``
    with ``A = [c, 1]``.  Then ``J^T J`` is the Schur complement of the brightness in the
    joint (pose, brightness) Gauss-Newton matrix, and ``J^T e = J_fixed^T e`` where the
    residual ``e`` is the fit's (orthogonal to ``A``).  Entries outside the mask are
    returned unchanged (they carry no weight).  A flat colour (no variance) leaves only the
    constant direction to project off, as the fit keeps gain 1 there."""
    m = mask[..., None, None].expand(*colour.shape, 1).to(J.dtype)  # [P, S, 3, 1]
    c = colour[..., None]  # [P, S, 3, 1]
    dims = (0, 1) if per_channel else (0, 1, 2)  # sum over the samples (and channels when pooled)
    n = m.sum(dims, keepdim=True).clamp(min=1)
    mc = (m * c).sum(dims, keepdim=True) / n
    mJ = (m * J).sum(dims, keepdim=True) / n
    dc = (c - mc) * m
    dJ = (J - mJ) * m
    var = (dc * dc).sum(dims, keepdim=True)  # [.., 1]
    cov = (dc * dJ).sum(dims, keepdim=True)  # [.., 6]
    flat = var <= 1e-12 * n
    slope = torch.where(flat, torch.zeros_like(cov), cov / torch.where(flat, torch.ones_like(var), var))
    out = dJ - dc * slope  # centred, then off the centred colour
    return torch.where(m > 0, out, J)


def perturb_pose(T: np.ndarray,  # [4, 4]
                 translation_m: float, rotation_deg: float, seed) -> np.ndarray:
    """``T`` moved by a random rigid motion of the given size: ``[4, 4]`` float64.

    The rotation is ``R' = dR @ R`` with ``dR`` a rotation by exactly ``rotation_deg``
    about a uniformly random axis; the translation is ``t' = t + d`` with ``d`` of norm
    exactly ``translation_m`` in a uniformly random direction.  So the pose error of
    ``T'`` against ``T`` (docs/conventions.md: ``|t' - t|`` and the geodesic angle of
    ``R'^T R``) is exactly ``(translation_m, rotation_deg)``.  ``seed`` is anything
    ``numpy.random.default_rng`` takes (the methods pass the pair's seed), so the
    motion is a pure function of it.
    """
    from scipy.spatial.transform import Rotation

    T0 = np.asarray(T, dtype=np.float64)
    ok, why = is_rigid(T0, tol=1e-6)
    if not ok:
        raise ValueError(f"perturb_pose: T must be a finite rigid 4x4 transform: {why}")
    if not (math.isfinite(translation_m) and translation_m >= 0):
        raise ConfigError(f"initial-pose perturbation: translation must be a finite number >= 0 m, got {translation_m!r}")
    if not (math.isfinite(rotation_deg) and 0 <= rotation_deg <= 180):
        raise ConfigError(f"initial-pose perturbation: rotation must be in [0, 180] degrees, got {rotation_deg!r}")
    rng = np.random.default_rng(seed)
    axis, direction = rng.normal(size=(2, 3))
    axis /= np.linalg.norm(axis)
    direction /= np.linalg.norm(direction)
    out = T0.copy()
    out[:3, :3] = Rotation.from_rotvec(np.deg2rad(rotation_deg) * axis).as_matrix() @ T0[:3, :3]
    out[:3, 3] = T0[:3, 3] + translation_m * direction
    return out


def refine_pose(
    T_init,  # [4, 4]
    points_ref: np.ndarray,  # [M, 3]
    xy_query: np.ndarray,  # [M, 2]
    camera: PinholeCamera,
    query_image: Tensor | None = None,  # [3, H, W] in [0, 1]
    patch_model: PatchModel | None = None,
    config: JointConfig = JointConfig(),
    observers: Sequence[Any] = (),
    stage: str = "refine",
    level_inputs: Callable[[float], tuple[Tensor, PatchModel]] | None = None,
    sigma_px: float | None = None,
) -> JointResult:
    """Run the joint optimisation of Eq. 3 to the end (``JointOptimizer`` for the args)."""
    return JointOptimizer(T_init, points_ref, xy_query, camera, query_image, patch_model, config,
                          observers, stage, level_inputs, sigma_px).result()


def reprojection_sigma(T,  # [4, 4] T_query_ref (numpy or torch)
                       points_ref,  # [M, 3] reference-camera points, metres
                       xy_query,  # [M, 2] their query keypoints, pixels
                       camera: PinholeCamera, floor: float) -> float:
    """The reprojection noise scale (px) of ``weighting=noise``: 1.4826 MAD of the
    reprojection residual components at ``T``, at least ``floor``.  At PnP's own solution
    over its refined inliers it measures the keypoints' noise, whatever start the
    refinement is then given (``refine_from_pnp``)."""
    def f64(a):
        return a.to(torch.float64) if isinstance(a, Tensor) else torch.from_numpy(np.asarray(a, np.float64))

    with torch.no_grad():
        uv, _ = camera.project(transform_points(f64(T), f64(points_ref)))
        return robust_sigma(uv - f64(xy_query), floor)


__all__ = ["Adam", "affine_brightness", "BRIGHTNESS_MODELS", "frame_brightness", "JointConfig", "JointResult", "JointOptimizer", "LossTerms", "perturb_pose", "project_brightness", "refine_pose", "reprojection_sigma",
           "robust_loss", "PRESETS", "ROBUST_LOSSES", "SOLVERS", "WEIGHTINGS", "LOSS_TERMS"]

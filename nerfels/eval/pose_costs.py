"""The objective a refinement minimised, evaluated at other poses (docs/results.md §3.69).

A photometric solve's objective depends on where it started: the patch models fix their
query pixels at the start pose (``NerfelPatches``, ``SplatPatches``), the noise model
estimates its scales there, and under ``robust_photo=student-t`` the colour scale moves
with every accepted step.  So "which of two ends is the lower minimum" has an answer
only for a stated objective.  :class:`StartObjective` rebuilds, for one pair, the objective
of the solve a method runs from a given start (``"gt"``, ``"pnp"`` or a pose file, as
``nerfels eval --start``): the same matches, PnP, selection and patch model (through the
harness's own ``PairEvaluator`` with the pair's seed, the method run for 0 iterations),
not stepped; :func:`costs_at` evaluates it at named poses and colour scales
(``nerfels.solve.information.pose_cost``).
"""

from __future__ import annotations

import dataclasses
from typing import Mapping

import numpy as np

from nerfels.methods import MethodContext


class StartObjective:
    """Per pair, the objective (a ``JointOptimizer``, not stepped) of ``method`` run from
    ``start`` with ``context``'s options (``match_cache`` / ``inversion_cache``: as
    ``nerfels eval``'s)."""

    def __init__(self, sequence, method: str, context: MethodContext, start: str,
                 match_cache=None, inversion_cache=None):
        from nerfels.eval.pair_solver import PairEvaluator
        from nerfels.methods.stages import RefinementCapture

        self.capture = RefinementCapture()
        # iters=0: the method builds everything the solve would and returns its start
        options = {**dict(context.options), "iters": 0}
        ctx = dataclasses.replace(context, start=start, options=options, refinement_capture=self.capture)
        self.evaluator = PairEvaluator(sequence, method, ctx, match_cache=match_cache,
                                       inversion_cache=inversion_cache)

    def problem(self, ref: str, query: str):
        """``(problem, st)``: the objective at its finest level (``RefinementCapture.problem``)
        and the PnP stage's output (``st.pnp_pose``: PnP's own pose; ``st.pnp.T_query_ref``:
        the start).  ValueError when the method fails the pair or has no photometric term."""
        rec = self.evaluator.evaluate(ref, query)
        if rec["status"] != "ok":
            raise ValueError(f"{ref} -> {query}: the method failed: {rec['reason']}")
        if self.capture.st is None or self.capture.patch_model is None:
            raise ValueError(f"{ref} -> {query}: no photometric refinement to evaluate")
        problem, _ = self.capture.problem()
        return problem, self.capture.st

    def solve_from(self, T_start: np.ndarray,  # [4, 4]
                   iters: int):
        """The ``JointResult`` of the last :meth:`problem`'s objective -- its patch model, with
        the query pixels its own start fixed, its matches and kernels -- solved for ``iters``
        iterations from another pose ``T_start``: a restart (the noise scales estimated at
        ``T_start``, as any solve's are at its start; ``refine.joint_problem``)."""
        from nerfels.geometry.camera import PinholeCamera
        from nerfels.methods.refine import joint_problem
        from nerfels.solve.patches import image_tensor

        c = self.capture
        joint = dataclasses.replace(c.joint, iters=int(iters), blur_sigmas=())
        camera = PinholeCamera.from_K(c.query.K, c.query.width, c.query.height)
        return joint_problem(c.st, np.asarray(T_start, np.float64), joint, camera, image_tensor(c.query.rgb),
                             c.patch_model).result()


def costs_at(problem, poses: Mapping[str, np.ndarray],  # name -> [4, 4] T_query_ref
             sigmas: Mapping[str, float | None]) -> dict:
    """``{"cost": {sigma_name: {pose_name: total}}, "profiled": {pose_name: score},
    "sigma_profiled": {pose_name: sigma}, "n_samples": {pose_name: n}, "sigmas": {sigma_name:
    value}}``: the objective at each pose under each colour scale (None: the problem's own,
    estimated at its start), and the profiled Student-t score (``PoseCost.profiled``)."""
    from nerfels.solve.information import pose_costs

    out: dict = {"cost": {n: {} for n in sigmas}, "profiled": {}, "sigma_profiled": {}, "n_samples": {},
                 "sigmas": {}}
    for p_name, T in poses.items():
        for s_name, c in zip(sigmas, pose_costs(problem, np.asarray(T, np.float64), list(sigmas.values()))):
            out["cost"][s_name][p_name] = c.total
            out["sigmas"][s_name] = c.sigma_photo
        out["profiled"][p_name], out["sigma_profiled"][p_name] = c.profiled, c.sigma_profiled
        out["n_samples"][p_name] = c.n_samples
    return out


__all__ = ["StartObjective", "costs_at"]

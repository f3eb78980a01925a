"""Regridding: the patches' query pixels re-chosen at the pose a solve reached, and solved again.

The splat (``SplatPatches``) and the Nerfels (``NerfelPatches``) fix their query pixels at
the start pose (a ``patch_size x patch_size`` grid over each sphere's projected box), and
the noise model (``weighting=noise``) estimates its colour scale there, so each start
defines its own objective and a solve's end says where it started (docs/results.md
§3.69: the oracle's from-truth and from-PnP ends on HoloLens, 0.17 deg apart, each the
lower under its own start's objective).  Regridding is an outer loop, as IRLS reweights:
after a solve ends at ``T_{r-1}``, round ``r``

1. chooses the pixels at ``T_{r-1}`` (the model's ``choose_pixels``; the splat's kept
   neighbour choice goes with the old pixels),
2. re-estimates the noise scales at ``T_{r-1}`` as at any start (the round is a fresh
   solve from there: ``sigma_photo`` at its start, ``sigma_px`` where the caller measures
   it, PnP's own pose for the methods),
3. runs the same solver with the same options from ``T_{r-1}`` to ``T_r``.

A fixed point ``T*`` is a pose at which the objective chosen at ``T*`` is minimal at
``T*``: a solve from the truth and one from PnP then minimise the same family of
objectives.  Patch models whose query pixels follow the pose (``PlanarPatches``,
``ColourPatches``: their samples are fixed in the reference) have no pixels to re-choose;
a round re-estimates their noise scales only.

Each round ends the loop when (``RegridRound.stop``, checked in this order):

- ``"fallback"``: its solve met a non-finite value; its start ``T_{r-1}`` is kept;
- ``"converged"``: ``T_r`` is within ``regrid_tol_deg`` and ``regrid_tol_m`` of ``T_{r-1}``
  (rotation: the geodesic angle; translation: ``|t_r - t_{r-1}|`` of ``T_query_ref``, the
  harness's errors); ``T_r`` is kept;
- ``"cost rose"``: its own objective (its pixels, the colour scale the solve ended with,
  ``nerfels.solve.information.pose_cost``) is higher at ``T_r`` than at ``T_{r-1}`` (by
  more than 1e-9 of it); the start is kept;
- ``"cycle"``: ``T_r`` is within the tolerances of an earlier solve's end ``T_j``,
  ``j < r - 1`` (the rounds revisit a pose); ``T_r`` is kept;
- ``"rounds"``: it was the ``regrid``-th round; ``T_r`` is kept.

The tolerances' defaults, 0.005 deg and 0.05 mm: at HoloLens' 496 px focal length 0.005 deg
moves a pixel 0.04 px and 0.05 mm at 1-3 m depth 0.01-0.02 px, far below the integer grid's
1 px step, so a round that moves less cannot change the next grid by more than a pixel at
a box edge; and both are 30-100 times below the 0.17 deg / 2 cm between the two starts'
ends this loop is meant to close.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Callable

import numpy as np

from nerfels._config import check_fields, setting
from nerfels.geometry.numpy_ops import pose_errors_np

REGRID_MAX = 20  # outer rounds (RegridConfig.regrid): each is a whole solve
STOPS = ("fallback", "converged", "cost rose", "cycle", "rounds")
# A round's end may cost more than its start by this fraction and not count as a rise: under
# robust_photo=student-t the colour scale moves with every accepted step, so the two ends are
# scored at the final scale, at which the solve's early steps were not judged.
_COST_SLACK = 1e-9


@dataclass(frozen=True)
class RegridConfig:
    """The outer loop's settings (module docstring); the field names are the methods' options.

    Attributes:
        regrid: rounds after the first solve (0: none, the solve as it was).
        regrid_tol_deg: a round moving the pose by less than this (degrees) and
            ``regrid_tol_m`` ends the loop (converged).
        regrid_tol_m: the translation part of that tolerance (metres).
    """

    regrid: int = setting(0, integer=True, ge=0, le=REGRID_MAX)
    regrid_tol_deg: float = setting(0.005, gt=0, le=1.0, unit="(degrees)")
    regrid_tol_m: float = setting(5e-5, gt=0, le=0.01, unit="(metres)")

    def __post_init__(self) -> None:
        check_fields(self)

    def to_dict(self) -> dict:
        return asdict(self)


def pose_moved(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:  # [4, 4], [4, 4]
    """``(rotation deg, translation m)`` between two ``T_query_ref`` (``pose_errors_np``)."""
    t, r = pose_errors_np(np.asarray(T_a, np.float64), np.asarray(T_b, np.float64))
    return float(r), float(t)


def choose_pixels_at(patch_model, T: np.ndarray) -> bool:  # [4, 4]
    """Re-choose ``patch_model``'s query pixels at ``T`` (its ``choose_pixels``); False for a
    model whose pixels follow the pose (nothing to choose)."""
    choose = getattr(patch_model, "choose_pixels", None)
    if choose is None:
        return False
    choose(np.asarray(T, np.float64))
    return True


@dataclass(frozen=True)
class RegridRound:
    """One round (JSON-ready through ``to_dict``).

    Attributes:
        round: 1, 2, ... (the first solve is round 0 and is not one of these).
        iterations: its solve's iterations; status, message: its solve's.
        cost_start, cost_end: its own objective at its start and its end, at the colour
            scale its solve ended with (``pose_cost``).
        sigma_photo: that scale.
        moved_deg, moved_m: how far its end is from its start.
        rechosen: whether the model had pixels to re-choose.
        stop: why the loop ended after it, "" when it went on (``STOPS``).
        T_query_ref: its end ``[4, 4]``.
    """

    round: int
    iterations: int
    status: str
    message: str
    cost_start: float
    cost_end: float
    sigma_photo: float | None
    moved_deg: float
    moved_m: float
    rechosen: bool
    stop: str
    T_query_ref: np.ndarray  # [4, 4]

    def to_dict(self) -> dict:
        out = asdict(self)
        out["T_query_ref"] = np.asarray(self.T_query_ref).tolist()
        return out


@dataclass(frozen=True)
class RegridOutcome:
    """The loop's answer: ``T_query_ref`` (the kept pose), ``result`` (the solve whose pose
    it is: the first solve's when no round is kept), ``rounds``, ``stop`` (the last round's
    reason; ``""`` when no round ran) and ``iterations`` (every round's, the first solve's
    not included)."""

    T_query_ref: np.ndarray  # [4, 4]
    result: Any  # JointResult
    rounds: tuple[RegridRound, ...]
    stop: str
    iterations: int

    def to_dict(self, config: RegridConfig) -> dict:
        return {**config.to_dict(), "rounds": [r.to_dict() for r in self.rounds], "stop": self.stop,
                "n_rounds": len(self.rounds), "iterations": self.iterations}


def regrid_solve(first, patch_model, solve: Callable[[np.ndarray, int], tuple[Any, Any]],
                 config: RegridConfig) -> RegridOutcome:
    """The outer loop (module docstring) after the first solve ``first`` (a ``JointResult``).

    ``solve(T_start, r)`` runs round ``r``'s solve from ``T_start [4, 4]`` with the
    caller's solver and options on ``patch_model`` (already regridded at ``T_start``) and
    returns ``(JointResult, problem)``, ``problem`` the ``JointOptimizer`` it ran (its
    objective is evaluated at the round's two ends)."""
    from nerfels.solve.information import pose_cost

    T_prev = np.asarray(first.T_query_ref, np.float64)
    ends = [T_prev]  # every solve's end, the first solve's included (the cycle test)
    kept, rounds, stop, iters = first, [], "", 0
    tol_r, tol_t = float(config.regrid_tol_deg), float(config.regrid_tol_m)
    for r in range(1, int(config.regrid) + 1):
        rechosen = choose_pixels_at(patch_model, T_prev)
        res, problem = solve(T_prev, r)
        iters += int(res.iterations)
        T = np.asarray(res.T_query_ref, np.float64)
        sigma = res.info.get("sigma_photo")
        c0 = pose_cost(problem, T_prev, sigma).total
        c1 = pose_cost(problem, T, sigma).total
        dr, dt = pose_moved(T_prev, T)
        if res.status != "ok":
            stop = "fallback"
        elif dr < tol_r and dt < tol_t:
            stop = "converged"
        elif not c1 <= c0 + _COST_SLACK * abs(c0):
            stop = "cost rose"
        elif any(a < tol_r and b < tol_t for a, b in (pose_moved(E, T) for E in ends[:-1])):
            stop = "cycle"
        elif r == int(config.regrid):
            stop = "rounds"
        rounds.append(RegridRound(r, int(res.iterations), res.status, res.message, float(c0), float(c1),
                                  None if sigma is None else float(sigma), dr, dt, rechosen, stop, T.copy()))
        if stop in ("fallback", "cost rose"):
            break
        kept, T_prev = res, T
        ends.append(T)
        if stop:
            break
    return RegridOutcome(np.asarray(kept.T_query_ref, np.float64).copy(), kept, tuple(rounds), stop, iters)


__all__ = ["REGRID_MAX", "RegridConfig", "RegridOutcome", "RegridRound", "STOPS", "choose_pixels_at", "pose_moved",
           "regrid_solve"]

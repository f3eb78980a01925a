"""Where a pose's information is, at one step of a run, for the debugger (no viewer here).

``step_information(problem, camera, T, ...)`` evaluates a finished run's objective (a
``nerfels.solve.joint.JointOptimizer``: ``nerfels.methods.stages.RefinementCapture.problem``)
at one pose with ``nerfels.solve.information.pose_information`` and derives what the
viewer's "Pull" tab and the rerun recording show (``StepInformation``):

- **pulls**: each patch's anchor (``patch_anchors``) projected into the query at ``T``
  and the image motion that the patch's own shift ``-H_p^+ g_p`` would cause
  (``patch_pulls``: ``pi(exp(shift_p) T X_p) - pi(T X_p)``, query pixels);
- **ellipsoids**: the covariance of the query camera's centre in the reference frame
  (the 3D scene's frame), for ``reprojection`` (keypoints only), ``photometric`` (patches
  only) and ``joint`` (the terms in the cost): centre ``inv(T)[:3, 3]``, half axes
  ``k sqrt(eig(C))`` along the eigenvectors (``ellipsoid``); None where the term does not
  see the centre (an infinite variance);
- **slices**: each term's cost along the six twist axes (``cost_slices``) through ``T``,
  rotation in degrees and translation in metres, over a range that holds the truth's
  and PnP's coordinates (``marks``, ``twist_coordinates`` about ``T``);
- **summary**: the answer in words (``summary``): each term's pose standard deviation
  (the root sum of the three per-axis ones, deg and cm), which term is better informed,
  and which patch pulls the pose farthest from the truth (its shift applied alone:
  the pose error before and after, measured as deg + cm).

With ``fd_step=h`` (the Pull tab's "secant step" field, ``nerfels record
--information-fd-step``) every figure is taken with the Jacobians as secants over
``+-h`` (``pose_information``'s ``fd_step``: the slope of the cost over that step, so
that roughness finer than ``h`` does not count as information; docs/results.md §3.49),
and the words say so.

Computed at human rate: for the step a person selects, cached by the caller, never per
solver step.  Tests: tests/viz/test_information.py (the pulls against an independent
projection, the ellipsoids' axes against the covariance's eigenvalues).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nerfels.geometry.numpy_ops import invert_pose, pose_errors_np

TERMS = ("reprojection", "photometric", "joint")
TERM_COLOURS = {"reprojection": (46, 134, 171), "photometric": (228, 87, 46), "joint": (60, 60, 60),
                "total": (60, 60, 60)}
"""RGB per term (the Solver tab's colours; ``joint`` and ``total`` are the objective)."""
TERM_NAMES = {"reprojection": "keypoints (reprojection)", "photometric": "photometric", "joint": "joint"}
PATCH_COLOURS = ((255, 210, 0), (0, 220, 255), (255, 80, 200), (120, 255, 80), (255, 140, 40), (170, 120, 255),
                 (255, 255, 255), (40, 160, 255))
"""The arrow colour of patch ``p`` is ``PATCH_COLOURS[p % len]``."""
PATCH_COLOUR_NAMES = ("yellow", "cyan", "pink", "lime", "orange", "violet", "white", "blue")
MIN_SLICE_R_DEG, MIN_SLICE_T_M = 0.5, 0.01  # the slices reach at least this far
MAX_SLICE_R_DEG, MAX_SLICE_T_M = 15.0, 0.5  # and at most this far (a far truth is then off the slice)
SLICE_MARGIN = 1.25  # the slices reach this much past the farthest mark


def ellipsoid(cov: np.ndarray,  # [3, 3] covariance (m^2)
              k: float = 1.0) -> tuple[np.ndarray, np.ndarray] | None:
    """``(half_axes [3], R [3, 3])`` of the ``k``-sigma ellipsoid of ``cov``: ``half_axes =
    k sqrt(eigenvalues)`` (ascending) along the columns of the rotation ``R`` (det +1);
    None when ``cov`` is not finite (a direction the term does not see)."""
    cov = np.asarray(cov, np.float64)
    if cov.shape != (3, 3) or not np.isfinite(cov).all():
        return None
    w, U = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.linalg.det(U) < 0:
        U[:, 0] = -U[:, 0]
    return k * np.sqrt(np.clip(w, 0.0, None)), U


def ellipsoid_mesh(centre: np.ndarray, half_axes: np.ndarray, R: np.ndarray,  # [3], [3], [3, 3]
                   n_lat: int = 10, n_lon: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices [V, 3] float32, faces [F, 3] uint32)``: a latitude-longitude mesh of the
    ellipsoid ``centre + R diag(half_axes) u``, ``|u| = 1``."""
    th = np.linspace(0.0, np.pi, n_lat + 1)
    ph = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    u = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    v = np.asarray(centre, np.float64) + (u * np.asarray(half_axes, np.float64)) @ np.asarray(R, np.float64).T
    faces = []
    for i in range(n_lat):
        for j in range(n_lon):
            a, b = i * n_lon + j, i * n_lon + (j + 1) % n_lon
            c, d = a + n_lon, b + n_lon
            faces += [(a, c, b), (b, c, d)]
    return v.astype(np.float32), np.asarray(faces, np.uint32)


def _rss(v) -> float:
    v = np.asarray(v, np.float64)
    return float(np.sqrt(np.sum(v ** 2))) if np.isfinite(v).all() else math.inf


@dataclass(frozen=True, eq=False)
class StepInformation:
    """``step_information``'s answer at one pose (module docstring).

    Attributes:
        T_query_ref: ``[4, 4]`` the pose (the selected step's).
        info: the ``nerfels.solve.information.PoseInformation`` there.
        uv: ``[P, 2]`` each patch anchor's query pixel at the pose (None: no anchors).
        pull: ``[P, 2]`` the image motion of that pixel under the patch's own shift.
        centre: ``[3]`` the query camera's centre in the reference frame.
        ellipsoids: term -> ``(half_axes [3], R [3, 3])`` at 1 sigma, or None (unseen).
        offsets_t_m, offsets_r_deg: ``[n]`` the slices' offsets; slices: term ->
            ``[6, n]`` costs (``reprojection``, ``photometric``, ``total``).
        marks: ``{"gt", "pnp", "current"}`` -> ``[6]`` twist coordinates about the pose
            (deg, m); a pose not given is left out.
        errors: ``{"current": (t_m, r_deg), "patches": [(t_m, r_deg) after each patch's
            shift]}`` against the truth (empty without one).
    """

    T_query_ref: np.ndarray
    info: object
    uv: np.ndarray | None
    pull: np.ndarray | None
    centre: np.ndarray
    ellipsoids: dict
    offsets_t_m: np.ndarray
    offsets_r_deg: np.ndarray
    slices: dict
    marks: dict
    errors: dict = field(default_factory=dict)

    def sigmas(self, term: str) -> tuple[float, float]:
        """``(sigma_r_deg, sigma_t_m)``: the root sum of squares of ``term``'s per-axis
        standard deviations (inf where it does not see an axis)."""
        t = self.info.terms[term]
        return _rss(t.sigma_r_deg), _rss(t.sigma_t_m)


def slice_ranges(marks: dict) -> tuple[float, float]:
    """``(reach_r_deg, reach_t_m)``: the slices' half ranges, holding every mark (module
    docstring's margins and bounds)."""
    pts = [np.asarray(m, np.float64) for m in marks.values()] or [np.zeros(6)]
    r = max(float(np.abs(p[:3]).max()) for p in pts)
    t = max(float(np.abs(p[3:]).max()) for p in pts)
    return (float(np.clip(SLICE_MARGIN * r, MIN_SLICE_R_DEG, MAX_SLICE_R_DEG)),
            float(np.clip(SLICE_MARGIN * t, MIN_SLICE_T_M, MAX_SLICE_T_M)))


def step_information(problem, camera, T: np.ndarray,  # a JointOptimizer, its PinholeCamera; [4, 4]
                     T_gt: np.ndarray | None = None, T_pnp: np.ndarray | None = None,
                     n_slice: int = 11, slices: bool = True, fd_step: float | None = None) -> StepInformation:
    """The figures of the module docstring at ``T_query_ref = T`` (``n_slice`` poses per
    axis, odd; ``slices=False`` skips the slices, the slow part; ``fd_step``: the
    Jacobians as secants over that step, rad and m of the twist; None: exact)."""
    from nerfels.solve.information import cost_slices, patch_anchors, patch_pulls, pose_information, twist_coordinates

    T = np.asarray(T, np.float64)
    info = pose_information(problem, T, fd_step=fd_step)
    uv = pull = None
    anchors = patch_anchors(problem.patch_model) if problem.patch_model is not None else None
    if anchors is not None and info.patches:
        uv, pull = patch_pulls(anchors, camera, T, np.stack([p.shift for p in info.patches]))
    ell = {}
    for term in TERMS:
        if term in info.terms:
            ell[term] = ellipsoid(info.terms[term].centre_cov_m2)
    marks = {"current": np.zeros(6)}
    for name, Tm in (("gt", T_gt), ("pnp", T_pnp)):
        if Tm is not None and np.isfinite(Tm).all():
            marks[name] = twist_coordinates(np.asarray(Tm, np.float64), T)
    reach_r, reach_t = slice_ranges(marks)
    if n_slice < 3 or n_slice % 2 == 0:
        raise ValueError(f"n_slice must be odd and >= 3, got {n_slice}")
    off_t, off_r = np.linspace(-reach_t, reach_t, n_slice), np.linspace(-reach_r, reach_r, n_slice)
    costs = cost_slices(problem, T, off_t, off_r) if slices else {}
    errors = {}
    if T_gt is not None:
        from nerfels.geometry.se3 import se3_exp
        import torch

        errors["current"] = tuple(float(v) for v in pose_errors_np(T, T_gt))
        errors["patches"] = [tuple(float(v) for v in pose_errors_np(
            se3_exp(torch.from_numpy(np.nan_to_num(p.shift))).numpy() @ T, T_gt)) for p in info.patches]
    return StepInformation(T, info, uv, pull, invert_pose(T)[:3, 3].copy(), ell, off_t, off_r, costs, marks, errors)


def _sig(r: float, t: float) -> str:
    if not (math.isfinite(r) and math.isfinite(t)):
        parts = [f"{r:.3g} deg" if math.isfinite(r) else "unbounded in rotation",
                 f"{100 * t:.3g} cm" if math.isfinite(t) else "unbounded in translation"]
        return " / ".join(parts)
    return f"{r:.3g} deg / {100 * t:.3g} cm"


def summary(si: StepInformation) -> str:
    """The answer in words (module docstring), e.g. "photometric sigma 0.13 deg / 0.4 cm
    vs keypoints 0.21 deg / 0.8 cm: the photometric term is better informed in rotation
    and translation; patch 3 pulls farthest from the truth: 0.6 deg / 1.1 cm (error 0.50
    deg / 1.2 cm -> 0.93 deg / 2.0 cm); 2 of 6 patches pull away"."""
    terms = si.info.terms
    out = []
    h = getattr(si.info, "fd_step", None)
    lead = "" if h is None else f"secant over {1000 * h:.3g} mm / mrad: "
    if "photometric" in terms and "reprojection" in terms:
        pr, pt = si.sigmas("photometric")
        kr, kt = si.sigmas("reprojection")
        better = [w for w, a, b in (("rotation", pr, kr), ("translation", pt, kt)) if a < b]
        worse = [w for w, a, b in (("rotation", pr, kr), ("translation", pt, kt)) if a >= b]
        verdict = ("the photometric term is better informed in " + " and ".join(better) if better
                   else "the keypoints are better informed in " + " and ".join(worse))
        if better and worse:
            verdict += f", the keypoints in {' and '.join(worse)}"
        out.append(f"photometric sigma {_sig(pr, pt)} vs keypoints {_sig(kr, kt)}: {verdict}")
    elif "reprojection" in terms:
        out.append(f"keypoints sigma {_sig(*si.sigmas('reprojection'))} (no photometric term)")
    P = len(si.info.patches)
    if P:
        shifts = [(p.shift_r_deg, p.shift_t_m) for p in si.info.patches]
        if si.errors.get("patches"):
            t0, r0 = si.errors["current"]
            d0 = r0 + 100 * t0
            dist = [r + 100 * t - d0 for t, r in si.errors["patches"]]
            worst = int(np.nanargmax(dist))
            away = sum(d > 0 for d in dist)
            t1, r1 = si.errors["patches"][worst]
            direction = "farthest from the truth" if dist[worst] > 0 else "least toward the truth (none pulls away)"
            px = "" if si.pull is None else f", its anchor moving {np.hypot(*np.nan_to_num(si.pull[worst])):.2g} px"
            out.append(f"patch {worst} pulls {direction}: {shifts[worst][0]:.3g} deg / {100 * shifts[worst][1]:.3g} cm"
                       f" alone (error {r0:.3g} deg / {100 * t0:.3g} cm -> {r1:.3g} deg / {100 * t1:.3g} cm{px}); "
                       f"{away} of {P} patches pull away from the truth")
        else:
            big = int(np.nanargmax([r + 100 * t for r, t in shifts]))
            out.append(f"patch {big} pulls farthest: {shifts[big][0]:.3g} deg / {100 * shifts[big][1]:.3g} cm "
                       "(no ground truth to say which way)")
    return lead + "; ".join(out)


def pull_image(query_rgb: np.ndarray,  # [H, W, 3]
               uv: np.ndarray, pull: np.ndarray,  # [P, 2], [P, 2] query pixels
               width: int = 340, gain: float | None = None) -> tuple[np.ndarray, float]:
    """``([h, width, 3] uint8, gain)``: the query image scaled to ``width`` with each
    patch's pull drawn as an arrow from its anchor (``PATCH_COLOURS``, a dot at the
    anchor, a short head), ``gain`` times its length (None: so that the longest arrow
    is 15% of the image width, never shortened)."""
    from nerfels_viz.evidence import _Canvas, _resize

    img, s = _resize(query_rgb, width)
    cv = _Canvas(img)
    box = (0, img.shape[0], 0, width)
    uv, pull = np.asarray(uv, np.float64).reshape(-1, 2), np.nan_to_num(np.asarray(pull, np.float64).reshape(-1, 2))
    if gain is None:
        longest = float(np.hypot(*pull.T).max(initial=0.0)) * s
        gain = 1.0 if longest == 0 else max(1.0, 0.15 * width / longest)
    for p, (a, d) in enumerate(zip(uv, pull)):
        c = PATCH_COLOURS[p % len(PATCH_COLOURS)]
        p0 = s * (a + 0.5) - 0.5
        p1 = p0 + gain * s * d
        cv.dot(p0, 2, c, box)
        cv.line(p0, p1, c, box)
        n = float(np.hypot(*(p1 - p0)))
        if n > 3:
            e = (p1 - p0) / n
            for ang in (2.6, -2.6):
                rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
                cv.line(p1, p1 + 6 * rot @ e, c, box)
    return img, float(gain)


def terms_markdown(si: StepInformation) -> str:
    """Each term's standard deviations per axis, shift and rank as a table."""
    rows = ["| term | sigma r (deg) | sigma t (cm) | shift | rank |", "|---|---|---|---|---|"]

    def f(v, scale=1.0):
        return "inf" if not math.isfinite(v) else f"{scale * v:.3g}"

    for term in TERMS:
        t = si.info.terms.get(term)
        if t is None:
            continue
        rows.append(f"| {TERM_NAMES[term]} | {', '.join(f(v) for v in t.sigma_r_deg)} | "
                    f"{', '.join(f(v, 100) for v in t.sigma_t_m)} | {t.shift_r_deg:.3g} deg / {100 * t.shift_t_m:.3g} cm"
                    f" | {t.rank} |")
    return "\n".join(rows)


def patches_markdown(si: StepInformation) -> str:
    """Each patch's arrow colour, pull (px), shift and its effect on the error."""
    if not si.info.patches:
        return ""
    head = "| patch | arrow | pull (px) | shift | rank |" + (" error after |" if si.errors.get("patches") else "")
    rows = [head, "|" + "---|" * (head.count("|") - 1)]
    for p, t in enumerate(si.info.patches):
        px = "-" if si.pull is None else f"{np.hypot(*np.nan_to_num(si.pull[p])):.3g}"
        row = (f"| {p} | {PATCH_COLOUR_NAMES[p % len(PATCH_COLOUR_NAMES)]} | {px} | {t.shift_r_deg:.3g} deg / "
               f"{100 * t.shift_t_m:.3g} cm | {t.rank} |")
        if si.errors.get("patches"):
            te, re_ = si.errors["patches"][p]
            row += f" {re_:.3g} deg / {100 * te:.3g} cm |"
        rows.append(row)
    return "\n".join(rows)


def normalised(y: np.ndarray) -> np.ndarray:
    """``(y - min) / (max - min)`` (a flat slice: 0); NaN stays NaN."""
    y = np.asarray(y, np.float64)
    if not np.isfinite(y).any():
        return y
    lo, hi = np.nanmin(y), np.nanmax(y)
    return (y - lo) / (hi - lo if hi > lo else 1.0)


__all__ = ["StepInformation", "step_information", "summary", "ellipsoid", "ellipsoid_mesh", "pull_image",
           "terms_markdown", "patches_markdown", "normalised", "slice_ranges", "TERMS", "TERM_COLOURS",
           "PATCH_COLOURS", "PATCH_COLOUR_NAMES"]

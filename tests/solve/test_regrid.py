"""``nerfels.solve.regrid``: the outer loop that re-chooses the patches' query pixels where a
solve ended and solves again.

- The loop's rules on a closed form: a "solve" whose minimum is an affine function of the
  pose its pixels were chosen at, ``m(g) = a g + b``.  With ``|a| < 1`` the rounds converge to
  the fixed point ``b / (1 - a)`` (asserted to the tolerance, and the number of rounds is the
  contraction's); ``a = -1`` makes a 2-cycle (``"cycle"``); a round whose own objective is
  higher at its end than at its start keeps its start (``"cost rose"``); a fallback keeps
  its start; ``regrid`` rounds at most.
- ``choose_pixels`` of the splat and of the Nerfels at ``T`` gives the pixels, rays and
  predictions of a model built at ``T`` (bit for bit), and drops what was kept for the old
  pixels (the splat's neighbour choice, the Nerfels' retained render).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry.se3 import se3_exp
from nerfels.solve.regrid import RegridConfig, choose_pixels_at, pose_moved, regrid_solve


def _tx(x: float) -> np.ndarray:  # [4, 4]: a translation of x metres along the camera's x axis
    T = np.eye(4)
    T[0, 3] = x
    return T


@dataclass
class _Result:  # the JointResult fields the loop reads
    T_query_ref: np.ndarray
    iterations: int = 7
    status: str = "ok"
    message: str = ""
    info: dict = None

    def __post_init__(self):
        self.info = {} if self.info is None else self.info


class _Grid:
    """A patch model whose only state is the pose its pixels were chosen at."""

    def __init__(self, g: float):
        self.g, self.chosen = g, []

    def choose_pixels(self, T) -> None:
        self.g = float(np.asarray(T)[0, 3])
        self.chosen.append(self.g)


class _Problem:
    """The objective of a grid chosen at ``g``: ``(x - m(g))^2`` (plus ``rise`` at the
    solve's end, to make a round that raises its own cost)."""

    def __init__(self, minimum: float, end: float | None = None, rise: float = 0.0):
        self.minimum, self.end, self.rise = minimum, end, rise
        self.patch_model = None

    def terms_at(self, T, sigma_photo=None):  # what pose_cost evaluates
        x = float(np.asarray(T)[0, 3])
        c = (x - self.minimum) ** 2 + (self.rise if self.end is not None and x == self.end else 0.0)
        total = torch.tensor(c, dtype=torch.float64)

        class Terms:
            pass

        t = Terms()
        t.total, t.brightness, t.frame_brightness = total, None, None
        return t, {}

    @property
    def config(self):
        class C:
            robust_photo = "none"
            reprojection = True
        return C()

    sigma_photo = 1.0


def _affine_solve(model: _Grid, a: float, b: float, calls: list):
    def solve(T_start, r):
        calls.append((r, float(np.asarray(T_start)[0, 3]), model.g))
        m = a * model.g + b
        return _Result(_tx(m)), _Problem(m)
    return solve


def test_a_contraction_converges_to_its_fixed_point():
    """m(g) = 0.5 g + 0.01: the fixed point 0.02 m; from a first solve at 0 the k-th round ends
    at 0.02 (1 - 0.5^(k+1)), so it moves 0.01 * 0.5^k and stops once that is below the tolerance."""
    a, b = 0.5, 0.01
    model, calls = _Grid(0.0), []
    first = _Result(_tx(b))  # the first solve, on pixels chosen at 0
    cfg = RegridConfig(regrid=20, regrid_tol_deg=0.005, regrid_tol_m=1e-5)
    out = regrid_solve(first, model, _affine_solve(model, a, b, calls), cfg)
    k = next(k for k in range(1, 30) if b * a**k < 1e-5)  # the first round moving less than the tolerance
    assert out.stop == "converged" and len(out.rounds) == k
    assert abs(out.T_query_ref[0, 3] - b / (1 - a)) < 2e-5
    # every round started where the last ended, with the pixels chosen there
    for (r, x0, g), rnd in zip(calls, out.rounds):
        assert x0 == g and rnd.rechosen
    assert [c[1] for c in calls[1:]] == pytest.approx([rd.T_query_ref[0, 3] for rd in out.rounds[:-1]])
    assert out.rounds[-1].moved_m < 1e-5 and all(rd.moved_m >= 1e-5 for rd in out.rounds[:-1])
    assert out.iterations == 7 * k
    np.testing.assert_array_equal(out.result.T_query_ref, out.rounds[-1].T_query_ref)


def test_rounds_cap_cycle_cost_rise_and_fallback():
    cfg3 = RegridConfig(regrid=3, regrid_tol_m=1e-6)
    # a slow contraction runs out of rounds: the last round's end is kept
    model, calls = _Grid(0.0), []
    out = regrid_solve(_Result(_tx(0.01)), model, _affine_solve(model, 0.9, 0.01, calls), cfg3)
    assert out.stop == "rounds" and len(out.rounds) == 3
    assert out.T_query_ref[0, 3] == pytest.approx(0.01 * sum(0.9**i for i in range(4)))
    # m(g) = -g + 0.02: 0.01 -> 0.01 (a fixed point at once) ... from 0: first end 0.02, then 0, then 0.02
    model = _Grid(0.0)
    out = regrid_solve(_Result(_tx(0.02)), model, _affine_solve(model, -1.0, 0.02, []),
                       RegridConfig(regrid=5, regrid_tol_m=1e-6))
    assert out.stop == "cycle" and len(out.rounds) == 2
    assert out.rounds[0].T_query_ref[0, 3] == pytest.approx(0.0) and out.T_query_ref[0, 3] == pytest.approx(0.02)

    # a round whose own objective is higher at its end: the start is kept, the loop ends
    def rising(T_start, r):
        x1 = float(np.asarray(T_start)[0, 3]) + 0.01
        return _Result(_tx(x1)), _Problem(minimum=x1, end=x1, rise=1.0)

    first = _Result(_tx(0.03))
    out = regrid_solve(first, _Grid(0.0), rising, cfg3)
    assert out.stop == "cost rose" and len(out.rounds) == 1 and out.result is first
    assert out.T_query_ref[0, 3] == 0.03 and out.rounds[0].cost_end > out.rounds[0].cost_start

    # a fallback keeps its start too
    def falling_back(T_start, r):
        return _Result(_tx(0.5), status="fallback", message="non-finite"), _Problem(0.5)

    out = regrid_solve(first, _Grid(0.0), falling_back, cfg3)
    assert out.stop == "fallback" and out.T_query_ref[0, 3] == 0.03 and out.rounds[0].message == "non-finite"


def test_a_model_without_pixels_is_solved_again_without_regridding():
    """Planar / colour patches follow the pose: nothing to re-choose (``rechosen`` False)."""
    class Planar:
        pass

    assert choose_pixels_at(Planar(), np.eye(4)) is False
    out = regrid_solve(_Result(_tx(0.0)), Planar(), lambda T, r: (_Result(_tx(0.0)), _Problem(0.0)),
                       RegridConfig(regrid=2))
    assert out.stop == "converged" and not out.rounds[0].rechosen


def test_pose_moved_is_the_harness_error():
    from nerfels.geometry.numpy_ops import pose_errors_np

    A = np.eye(4)
    B = se3_exp(torch.tensor([0.0, 0.01, 0.0, 0.03, -0.04, 0.0], dtype=torch.float64)).numpy()
    t, r = pose_errors_np(B, A)
    assert pose_moved(A, B) == pytest.approx((r, t))
    assert pose_moved(A, B)[0] == pytest.approx(math.degrees(0.01), rel=1e-9)


@pytest.mark.parametrize("kw, field", [({"regrid": -1}, "regrid"), ({"regrid": 21}, "regrid"),
                                       ({"regrid": 1.5}, "regrid"), ({"regrid": True}, "regrid"),
                                       ({"regrid_tol_deg": 0.0}, "regrid_tol_deg"),
                                       ({"regrid_tol_m": float("nan")}, "regrid_tol_m"),
                                       ({"regrid_tol_m": 1.0}, "regrid_tol_m")])
def test_bad_settings_are_one_line_errors(kw, field):
    with pytest.raises(ConfigError) as e:
        RegridConfig(**kw)
    msg = str(e.value)
    assert f"RegridConfig.{field}" in msg and "\n" not in msg


# -- choose_pixels of the models whose pixels are fixed ------------------------------------------------


def _plane_scene():
    from tests.solve.test_information import CAM, _plane_images, _T_true

    T_true = _T_true()
    ref, query = _plane_images(T_true.numpy())
    return CAM, T_true, ref, query


def test_splat_choose_pixels_is_a_model_built_there():
    from nerfels.solve.splat import SplatConfig, SplatPatches

    cam, T_true, ref, _ = _plane_scene()
    depth = np.full((cam.height, cam.width), 2.0)
    xy = np.array([[40, 30], [80, 60], [120, 90]], np.float64)
    points = cam.unproject(torch.from_numpy(xy), torch.full((3,), 2.0, dtype=torch.float64)).numpy()
    cfg = SplatConfig(radius=0.15, patch_size=8)
    T_a = T_true
    T_b = se3_exp(torch.tensor([0.02, -0.01, 0.015, 0.05, 0.03, -0.02], dtype=torch.float64)) @ T_true
    moved = SplatPatches(ref, depth, points, cam, cam, cfg, T_query_ref_init=T_a)
    moved.predict(T_a)  # a neighbour choice kept for the old pixels
    moved.choose_pixels(T_b)
    assert moved._index is None
    fresh = SplatPatches(ref, depth, points, cam, cam, cfg, T_query_ref_init=T_b)
    assert not torch.equal(SplatPatches(ref, depth, points, cam, cam, cfg, T_query_ref_init=T_a).uv, fresh.uv)
    assert torch.equal(moved.uv, fresh.uv) and torch.equal(moved.inside, fresh.inside)
    p, q = moved.predict(T_b), fresh.predict(T_b)
    assert torch.equal(p.colour, q.colour) and torch.equal(p.mask, q.mask)


def test_nerfels_choose_pixels_is_a_model_built_there():
    from nerfels.render.volume import RenderConfig
    from nerfels.solve.nerfel_patches import NerfelPatches
    from tests.solve.test_nerfel_patches import BlobField, _scene

    cam, T_rn, codes, T_qr = _scene()
    render = RenderConfig(radius=0.3, n_coarse=8, n_fine=0)
    T_b = se3_exp(torch.tensor([0.02, -0.01, 0.015, 0.05, 0.03, -0.02], dtype=torch.float64)) @ T_qr
    moved = NerfelPatches(BlobField(), codes, T_rn, T_qr, cam, render, patch_size=6)
    moved.predict_retaining(T_qr)  # a render kept for the old pixels
    moved.choose_pixels(T_b)
    assert moved._retained is None
    fresh = NerfelPatches(BlobField(), codes, T_rn, T_b, cam, render, patch_size=6)
    assert not torch.equal(NerfelPatches(BlobField(), codes, T_rn, T_qr, cam, render, patch_size=6).uv, fresh.uv)
    for name in ("uv", "rays_d", "rays_o", "inside"):
        assert torch.equal(getattr(moved, name), getattr(fresh, name)), name
    p, q = moved.predict(T_b), fresh.predict(T_b)
    assert torch.equal(p.colour, q.colour) and torch.equal(p.mask, q.mask)
    (_, J), (_, K) = moved.predict_with_jacobian(T_b), fresh.predict_with_jacobian(T_b)
    assert torch.equal(J, K)

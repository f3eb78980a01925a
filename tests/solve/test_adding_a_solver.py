"""docs/architecture.md's "Adding a solver": that very code, run here, is a solver of the
joint refinement: the config, the methods' options and the viewer's Solver field take
it, it reaches the known optimum of a noiseless reprojection problem, and its poses are
the undamped Gauss-Newton iteration written out here from the analytic Jacobian."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.geometry.se3 import se3_exp
from nerfels.solve.joint import JointConfig, refine_pose
from nerfels.solve.lm import reprojection_jacobian
from nerfels.solve.solvers import available_solvers

pytestmark = pytest.mark.usefixtures("one_torch_thread")
DOC = Path(__file__).resolve().parents[2] / "docs" / "architecture.md"
F64 = torch.float64


@pytest.fixture
def gauss_newton():
    """The documented example, executed; the solver unregistered afterwards."""
    from nerfels.solve import solvers

    text = DOC.read_text()
    section = text[text.index("## Adding a solver"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    namespace: dict = {"__name__": "gauss_newton_example"}
    exec(compile(code, str(DOC), "exec"), namespace)
    yield namespace["GaussNewton"]
    solvers._SOLVER_FACTORIES.pop("gauss-newton", None)


def _problem(pair, n=40):
    """Noiseless matches at 1.8-3.6 m and a start 3 degrees / 8 cm from the truth."""
    rng = np.random.default_rng(2)
    xy = rng.uniform([20, 20], [300, 220], (n, 2))
    z = rng.uniform(1.8, 3.6, n)
    X = np.c_[xy, np.ones(n)] @ np.linalg.inv(pair.ref.K).T * z[:, None]
    q = (X @ pair.T_gt[:3, :3].T + pair.T_gt[:3, 3]) @ pair.query.K.T
    xq = q[:, :2] / q[:, 2:]
    T0 = se3_exp(torch.tensor([0.03, -0.03, 0.03, 0.05, -0.04, 0.05], dtype=F64)).numpy() @ pair.T_gt
    return X, xq, PinholeCamera.from_K(pair.query.K, pair.query.width, pair.query.height), T0


def test_the_documented_solver_reaches_the_optimum_and_is_gauss_newton(wall_pair, gauss_newton):
    assert "gauss-newton" in available_solvers()
    X, xq, cam, T0 = _problem(wall_pair)
    assert pose_errors_np(T0, wall_pair.T_gt)[1] > 2.5
    cfg = JointConfig(solver="gauss-newton", lambda_photo=0.0, iters=50)
    res = refine_pose(T0, X, xq, cam, None, None, cfg)
    t, r = pose_errors_np(res.T_query_ref, wall_pair.T_gt)
    assert res.status == "ok" and res.iterations <= 8 and t < 1e-9 and r < 1e-7, (res.iterations, t, r)
    assert res.info["solver"] == "gauss-newton" and res.loss_final["total"] < 1e-14
    # every step taken (no acceptance), no damping
    assert (res.history["accepted"] == 1.0).all() and np.isnan(res.history["damping"]).all()
    # the same iteration written out: T <- exp(-(J^T J)^-1 J^T r) T
    T = torch.from_numpy(T0)
    Xt, xt = torch.from_numpy(X), torch.from_numpy(xq)
    for _ in range(3):
        uv, J = reprojection_jacobian(T, Xt, cam)
        Jf, rf = J.reshape(-1, 6), (uv - xt).reshape(-1)
        T = se3_exp(-torch.linalg.solve(Jf.T @ Jf, Jf.T @ rf)) @ T
    three = refine_pose(T0, X, xq, cam, None, None, cfg.replace(iters=3))
    assert three.iterations == 3
    np.testing.assert_allclose(three.T_query_ref, T.numpy(), rtol=0, atol=1e-12)


def test_the_methods_and_the_viewer_field_take_it(tmp_path, gauss_newton):
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.methods import MethodContext, get_method
    from nerfels_viz.viser_app.panels.options import add_option_fields

    seq = open_sequence(write_synthetic_sequence(tmp_path / "seq", SynthConfig(frames=2, width=160, height=120),
                                                 progress=False))
    m = get_method("planar", MethodContext(features="gt", keypoint_noise_px=1.0,
                                           options={"solver": "gauss-newton", "iters": "4", "lambda_photo": "0"}))
    res = m.estimate(seq[0], seq[1])
    assert res.status == "ok", res.reason
    assert res.extras["refine"]["solver"] == "gauss-newton" and res.extras["iterations"] <= 4
    assert not np.array_equal(res.T_query_ref, res.T_query_ref_init) and np.isfinite(res.T_query_ref).all()

    class Gui:
        def __init__(self):
            self.dropdowns = {}

        def add_dropdown(self, label, options, initial_value=None, hint=None):
            self.dropdowns[label] = tuple(options)
            return label

        def add_text(self, label, initial_value="", hint=None):
            return label

    gui = Gui()
    add_option_fields(gui, {})
    assert "gauss-newton" in gui.dropdowns["Solver"]


def test_a_solver_without_a_valid_need_is_refused(gauss_newton):
    from nerfels.errors import ConfigError
    from nerfels.solve.solvers import _SOLVER_FACTORIES, make_solver, register_solver

    @register_solver("confused")
    class Confused(gauss_newton):
        needs = "hessian"

    try:
        with pytest.raises(ConfigError, match="needs must be one of gradient, jacobian"):
            make_solver("confused", JointConfig())
    finally:
        _SOLVER_FACTORIES.pop("confused", None)
    assert math.isfinite(JointConfig(solver="gauss-newton").lm_step_tol)

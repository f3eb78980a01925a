"""iNeRF's stops (nerfels.methods.inerf.refine_inerf on solve.problem's loop): a renderer
that turns non-finite at step N ends the run there with the last finite pose (step
N - 1) and N updates; a non-finite gradient at step N returns step N's pose; the
events end on the stop with the pose returned."""

from __future__ import annotations

import numpy as np
import torch

from nerfels.geometry import se3_exp
from nerfels.methods.inerf import InerfConfig, refine_inerf
from nerfels.solve.events import Recorder

from .test_inerf_method import _room_pair, room_render


def _setup():
    K, W, H, T_wr, T_gt, image = _room_pair()
    xi0 = torch.tensor([0.02, -0.015, 0.01, 0.04, -0.03, 0.05], dtype=torch.float64)
    T_init = (se3_exp(xi0) @ torch.as_tensor(T_gt)).numpy()
    interest = np.zeros((H, W), bool)
    interest[::7, ::5] = True
    return K, T_wr, T_init, image, interest


def _counting(render, bad_from: int, how):
    calls = {"n": 0}

    def r(o, d):
        out = render(o, d)
        calls["n"] += 1
        return how(out) if calls["n"] > bad_from else out

    return r


def test_a_non_finite_render_returns_the_last_finite_pose():
    K, T_wr, T_init, image, interest = _setup()
    cfg = InerfConfig.preset("cpu", iters=20, batch_rays=128)
    full = Recorder()
    refine_inerf(room_render, T_wr, T_init, K, image, interest, cfg, [full], seed=3)
    rec = Recorder()
    res = refine_inerf(_counting(room_render, 6, lambda c: c * float("nan")), T_wr, T_init, K, image, interest, cfg,
                       [rec], seed=3)
    assert res.status == "fallback" and res.message == "non-finite loss or pose at step 6; returned step 5"
    assert res.iterations == 6 and len(res.losses) == 6
    poses = full.poses("inerf")
    np.testing.assert_array_equal(res.T_query_ref, poses[5])
    steps = rec.steps("inerf")
    assert [s.step for s in steps] == list(range(7))
    np.testing.assert_array_equal(steps[-1].T_query_ref, poses[5])  # the stop shows the pose returned
    np.testing.assert_array_equal(rec.poses("inerf")[:6], poses[:6])


def test_a_non_finite_gradient_returns_that_steps_pose():
    K, T_wr, T_init, image, interest = _setup()
    cfg = InerfConfig.preset("cpu", iters=20, batch_rays=128)
    full = Recorder()
    refine_inerf(room_render, T_wr, T_init, K, image, interest, cfg, [full], seed=3)

    def nan_grad(c):  # the same colours, a NaN gradient
        return c + 0.0 * torch.sqrt(0.0 * c)

    res = refine_inerf(_counting(room_render, 4, nan_grad), T_wr, T_init, K, image, interest, cfg, seed=3)
    assert res.status == "fallback" and res.message == "non-finite gradient at step 4; returned step 4"
    assert res.iterations == 4 and len(res.losses) == 5
    np.testing.assert_array_equal(res.T_query_ref, full.poses("inerf")[4])

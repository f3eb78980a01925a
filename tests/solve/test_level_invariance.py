"""Coarse to fine keeps no state from a level into the next that the level does not
rebuild (``JointOptimizer``, "Coarse to fine"): the last level of a two-level LM run is,
bit for bit, the one-level run started at the pose where that level began -- whatever
per-level state there is (the noise scales, the damping, the best iterate, each patch's
matched query blur, the images) is built again at the level's start.  On the per-patch
blurred plane of test_blur_match.py, with ``query_blur_match`` on."""

from __future__ import annotations

import numpy as np
import torch

from nerfels.geometry.se3 import se3_exp
from nerfels.solve.blur import blur_rgb
from nerfels.solve.events import Recorder
from nerfels.solve.joint import JointConfig, JointOptimizer

from .test_blur_match import CANDIDATES, _problem
from .test_patch_bias import _T_true


def _solve(config, T_start, levels: bool):
    base = _problem(config.replace(blur_sigmas=()), T_start)
    query, model = base.query_image, base.patch_model

    def level_inputs(sigma: float):
        image = blur_rgb(query.numpy().transpose(1, 2, 0), sigma)
        return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))), model

    rec = Recorder()
    problem = JointOptimizer(T_start, base.points.numpy(), base.xy.numpy(), base.camera, query, model,
                             config if levels else config.replace(blur_sigmas=()), [rec], level_inputs=level_inputs,
                             sigma_px=0.5)
    while problem.step():
        pass
    return problem, rec


def test_the_last_level_is_the_one_level_run_from_its_start():
    cfg = JointConfig.preset("noise", reprojection=False, iters=6, blur_sigmas=(1.5, 0.0),
                             query_blur_match=CANDIDATES)
    T_start = se3_exp(torch.tensor([0.004, -0.003, 0.002, 0.01, -0.008, 0.006], dtype=torch.float64)) @ _T_true()
    two, rec = _solve(cfg, T_start, levels=True)
    info = two.result().info
    start = info["levels"][1]["start_step"]
    assert 0 < start < len(rec.steps("refine")) - 1
    T_mid = torch.from_numpy(rec.steps("refine")[start].T_query_ref)
    one, _ = _solve(cfg, T_mid, levels=False)
    assert len(info["query_blur_match"]) == 2  # a matching per level
    assert info["query_blur_match"][1] == one.result().info["query_blur_match"][0]
    np.testing.assert_array_equal(two.result().T_query_ref, one.result().T_query_ref)

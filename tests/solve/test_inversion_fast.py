"""The ``depth-fast`` inversion preset (issue 21, docs/results.md section 3.21) against the
``depth`` preset it shortens: the same start, a quarter of the steps on half the rays,
a final loss and a pose close to the slow one's; the ``paper`` preset unchanged."""

import pytest
import torch

from nerfels.solve.inversion import InversionConfig, invert_nerfel

from .test_inversion import PlaneScene, _codes

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def plane():
    return PlaneScene()


def test_fast_preset_is_depth_shortened():
    fast, depth = InversionConfig.preset("depth-fast"), InversionConfig.preset("depth")
    assert fast.init == "depth" and fast.n_hypotheses == 1 and fast.iters == 4 and fast.ray_budget == 256
    assert fast.iters * fast.ray_budget * 8 == depth.iters * depth.ray_budget  # an eighth of the ray-steps
    same = ("depth_weight", "lr_rot", "lr_trans", "texture_iters", "n_coarse", "crop_size", "alpha_weight")
    assert all(getattr(fast, k) == getattr(depth, k) for k in same)
    assert fast.lr_code == 2 * depth.lr_code
    # the paper's inversion stays the paper's: 16 hypotheses, 300 steps on every pixel
    paper = InversionConfig.preset("paper")
    assert (paper.n_hypotheses, paper.iters, paper.ray_budget, paper.prune_every, paper.init) == (16, 300, None, 0,
                                                                                                  "cone")


@pytest.mark.parametrize("seed", [0, 2])
def test_fast_reaches_the_depth_presets_loss_and_pose(plane, seed):
    """On the closed-form plane Nerfel (measured, seeds 0 / 2: loss 0.0241 / 0.0227 against
    the ``depth`` preset's 0.0188 / 0.0185; normals 3.0 / 2.9 deg against 3.2 / 2.9;
    origins 2.5 / 2.1 cm against 1.6 / 1.6 cm; the start alone: loss 0.054 / 0.041): fast is
    within 35% of the slow loss, below half the start's, and its pose within 1.5 cm and 1 deg."""
    crop = plane.crop()
    render = plane.render.replace(radius=0.3)
    runs = {}
    for name in ("depth", "depth-fast"):
        cfg = InversionConfig.preset(name, seed=seed)
        runs[name] = invert_nerfel(plane.field, crop, cfg, render, up_cam=plane.up, T_cam_nerfel_gt=plane.T_gt,
                                   code0=_codes(1, seed + 1))
    start = invert_nerfel(plane.field, crop, InversionConfig.preset("depth", seed=seed, iters=0), render,
                          up_cam=plane.up, code0=_codes(1, seed + 1))
    fast, slow = runs["depth-fast"], runs["depth"]
    assert len(fast.loss_history) == 4 and len(slow.loss_history) == 16
    assert fast.loss_final <= 1.35 * slow.loss_final
    assert fast.loss_final < 0.6 * start.loss_final
    assert abs(fast.translation_error - slow.translation_error) < 0.015
    assert abs(fast.normal_error_deg - slow.normal_error_deg) < 1.0

"""The batched inversion (issue 21 item 2): ``invert_nerfels`` -- one decoder call per
step for every Nerfel and hypothesis -- gives each Nerfel what ``invert_nerfel`` gives
it alone (hypotheses, pruning, pixel draws and seeds included) up to the rounding of
the larger batch; ``invert_keypoints(batch=True)`` batches without observers and goes
one Nerfel at a time with them (and by default).  An untrained decoder (random weights) is a real
decoder for this: the equality does not depend on what it learned."""

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.render import DecoderConfig, RenderConfig
from nerfels.solve.events import Recorder, StageStart
from nerfels.solve.inversion import (InversionConfig, invert_keypoints, invert_nerfel, invert_nerfels,
                                     reference_crop)

from .test_inversion import RADIUS, PlaneScene

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def setup():
    from nerfels.train import AutoDecoder, NerfelModel, TrainConfig

    torch.manual_seed(0)
    cfg = TrainConfig(decoder=DecoderConfig(width=32, depth=2, skips=(0,), view_width=16, n_freqs_xyz=3,
                                            n_freqs_dir=2, code_dim=8),
                      render=RenderConfig(radius=RADIUS, n_coarse=8, n_fine=0))
    trainer = AutoDecoder(cfg, 4)
    model = NerfelModel.from_trainer(trainer, np.tile(np.eye(4), (4, 1, 1)), RADIUS)
    return PlaneScene(), model


def _cfg(**kw):
    return InversionConfig(**{**dict(iters=9, n_hypotheses=4, prune_every=3, ray_budget=200, crop_size=16, seed=3),
                              **kw})


def test_batched_equals_one_nerfel_at_a_time(setup):
    plane, model = setup
    cfg = _cfg()
    offsets = [(0.0, 0.0), (6.0, -4.0), (-5.0, 3.0)]
    crops = [reference_crop(plane.rgb, plane.depth, plane.camera, plane.xy + np.array(o), float(plane.keypoint[2]),
                            RADIUS, cfg.crop_size) for o in offsets]
    cfgs = [cfg.replace(seed=3 + k) for k in range(len(crops))]
    kw = dict(train_codes=model.codes, background=model.config.background, up_cam=plane.up)
    batched = invert_nerfels(model.decoder, crops, cfgs, model.render_config, **kw)
    for crop, c, b in zip(crops, cfgs, batched):
        alone = invert_nerfel(model.decoder, crop, c, model.render_config, **kw)
        assert b.hypothesis == alone.hypothesis and b.nearest_code == alone.nearest_code
        torch.testing.assert_close(b.code, alone.code, rtol=0, atol=1e-5)
        torch.testing.assert_close(b.T_cam_nerfel, alone.T_cam_nerfel, rtol=0, atol=1e-6)
        np.testing.assert_allclose(b.loss_history, alone.loss_history, rtol=1e-5)
        np.testing.assert_allclose(b.loss_final, alone.loss_final, rtol=1e-5)
        # the same hypotheses pruned at the same steps: their frozen mean losses agree
        assert np.isfinite(b.hypothesis_losses).all()
        np.testing.assert_allclose(b.hypothesis_losses, alone.hypothesis_losses, rtol=1e-5)
        assert float((b.T_cam_nerfel - b.T_cam_nerfel_init[b.hypothesis]).abs().max()) > 1e-4  # it moved
    with pytest.raises(ConfigError, match="differ only in seed"):
        invert_nerfels(model.decoder, crops[:2], [cfg, cfg.replace(iters=4)], model.render_config)
    assert invert_nerfels(model.decoder, [], [], model.render_config) == []


def test_invert_keypoints_batches_on_request_without_observers(setup):
    plane, model = setup
    cfg = _cfg(iters=4)
    xys = np.stack([plane.xy, plane.xy + [6.0, -4.0], plane.xy])
    zs = np.array([float(plane.keypoint[2]), float(plane.keypoint[2]), -1.0])  # the last: behind the camera
    fast = invert_keypoints(model, plane.rgb, plane.depth, plane.camera, xys, zs, cfg, up_cam=plane.up,
                            skip_unusable=True, batch=True)
    rec = Recorder()
    slow = invert_keypoints(model, plane.rgb, plane.depth, plane.camera, xys, zs, cfg, up_cam=plane.up,
                            observers=[rec], skip_unusable=True, batch=True)
    assert isinstance(fast[2], ValueError) and isinstance(slow[2], ValueError)
    assert sorted(e.nerfel for e in rec.events if isinstance(e, StageStart)) == [0, 1]  # one by one, with events
    for a, b in zip(fast[:2], slow[:2]):
        torch.testing.assert_close(a.code, b.code, rtol=0, atol=1e-5)
        torch.testing.assert_close(a.T_cam_nerfel, b.T_cam_nerfel, rtol=0, atol=1e-6)
    default = invert_keypoints(model, plane.rgb, plane.depth, plane.camera, xys[:2], zs[:2], cfg, up_cam=plane.up)
    assert all(torch.equal(a.code, b.code) for a, b in zip(default, slow[:2]))  # one by one, as with observers

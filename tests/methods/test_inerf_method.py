"""The ``inerf`` method: the optimiser on an exact, differentiable stand-in renderer (a
textured room box) reduces a small pose error; events; the method end to end on a
briefly trained scene NeRF of a synthetic room; options and bad model files."""

import numpy as np
import pytest
import torch

from nerfels.errors import ConfigError
from nerfels.geometry import make_pose, pose_errors, se3_exp
from nerfels.methods import MethodContext, get_method
from nerfels.methods.inerf import InerfConfig, interest_mask, refine_inerf, split_options
from nerfels.render.scene_nerf import box_near_far
from nerfels.solve.events import Recorder, StageEnd, StageStart, StepState

HALF = (2.0, 1.5, 1.2)  # the stand-in room's half sizes (metres), centred at the world origin


def _texture(p):  # [..., 3] world points -> [..., 3] colours in [0, 1], smooth in 3D
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    return torch.stack([0.5 + 0.3 * torch.sin(3 * x + 1) * torch.cos(2 * y),
                        0.5 + 0.3 * torch.sin(2.5 * z - x) * torch.cos(1.5 * y + 0.3),
                        0.5 + 0.3 * torch.cos(2 * x + 3 * z)], -1)


def room_render(o, d):
    """Exact render of the inside of the room: the texture at the ray's exit of the box."""
    _, t1, _ = box_near_far(o, d, HALF, 0.0, 100.0)
    return _texture(o + t1[:, None] * d)


def _room_pair():
    K = np.array([[60.0, 0, 39.5], [0, 60.0, 29.5], [0, 0, 1]])
    W, H = 80, 60
    T_world_ref = make_pose(torch.eye(3, dtype=torch.float64), torch.tensor([0.3, 0.1, -0.2], dtype=torch.float64))
    T_query_ref = se3_exp(torch.tensor([0.05, -0.2, 0.03, 0.1, 0.02, 0.2], dtype=torch.float64))
    T_world_query = T_world_ref @ torch.linalg.inv(T_query_ref)
    from nerfels.train.scene import pixel_rays

    v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    o, d = pixel_rays(torch.as_tensor(K), T_world_query, u.reshape(-1), v.reshape(-1))
    image = (room_render(o, d).reshape(H, W, 3).numpy() * 255).round().astype(np.uint8)
    return K, W, H, T_world_ref.numpy(), T_query_ref.numpy(), image


def test_interest_mask_dilates_keypoints():
    m = interest_mask(np.array([[3.2, 4.7], [100.0, 1.0], [-5.0, 2.0]]), 10, 8, 1)
    assert m.sum() == 9 and m[4:7, 2:5].all()  # (3, 5) dilated to 3 x 3; outside keypoints ignored
    assert interest_mask(np.array([[0.0, 0.0]]), 10, 8, 0).sum() == 1


def test_optimiser_reduces_a_small_pose_error_with_an_exact_renderer():
    K, W, H, T_wr, T_gt, image = _room_pair()
    xi0 = torch.tensor([0.02, -0.015, 0.01, 0.04, -0.03, 0.05], dtype=torch.float64)  # ~1.6 deg, 7 cm
    T_init = (se3_exp(xi0) @ torch.as_tensor(T_gt)).numpy()
    t0, r0 = (float(e) for e in pose_errors(torch.as_tensor(T_init), torch.as_tensor(T_gt)))
    rec = Recorder(wants={"patches"})
    cfg = InerfConfig.preset("cpu", iters=80, batch_rays=256, patch_grid=4, emit_every=10)
    interest = np.zeros((H, W), bool)
    interest[::7, ::5] = True
    res = refine_inerf(room_render, T_wr, T_init, K, image, interest, cfg, [rec], seed=1)
    t1, r1 = (float(e) for e in pose_errors(torch.as_tensor(res.T_query_ref), torch.as_tensor(T_gt)))
    # measured: 1.54 deg / 7.2 cm -> 0.21 deg / 0.66 cm, loss 1e-3 -> 4e-6 (uint8 image)
    assert r1 < 0.3 * r0 and t1 < 0.3 * t0, (r0, t0, r1, t1)
    assert res.status == "ok" and res.iterations == 80 and res.losses[-1] < 0.2 * res.losses[0]
    # events: start, every 10th step and the final one, end
    kinds = [type(e) for e in rec.events]
    assert kinds[0] is StageStart and kinds[-1] is StageEnd and kinds.count(StepState) == 9
    steps = rec.steps("inerf")
    assert [s.step for s in steps] == list(range(0, 81, 10))
    np.testing.assert_allclose(steps[-1].T_query_ref, res.T_query_ref)
    s = steps[0]
    assert set(s.losses) == {"photometric", "total"} and s.reprojection_px is None
    assert s.patch_counts.tolist() == [192, 64]  # 0.75 of 256 from the interest regions
    assert s.patches.rendered.shape == (2, 4, 4, 3) and s.patches.mask.all()
    np.testing.assert_allclose(s.patches.residual, s.patches.rendered - s.patches.observed)
    u, v = s.patches.uv[0].reshape(-1, 2).T.astype(int)
    assert interest[v, u].all()  # group 0 rays come from the interest regions
    np.testing.assert_allclose(s.patches.observed[0].reshape(-1, 3), image[v, u] / 255.0, atol=1e-6)
    assert rec.events[0].info["n_interest_pixels"] == int(interest.sum())


def test_options_split_and_errors():
    cfg, kp, rest = split_options({"preset": "cpu", "iters": "7", "lr": "0.02", "keypoints": "matched",
                                   "ransac_px": "6"})
    assert (cfg.iters, cfg.batch_rays, cfg.lr, kp, rest) == (7, 512, 0.02, "matched", {"ransac_px": "6"})
    assert InerfConfig.preset("inerf") == InerfConfig(iters=300, lr=0.01, lr_decay=0.8, batch_rays=2048)
    assert InerfConfig().lr_at(100) == pytest.approx(0.008)
    with pytest.raises(ConfigError, match="keypoints"):
        split_options({"keypoints": "all"})
    with pytest.raises(ConfigError, match="unknown inerf preset"):
        split_options({"preset": "fast"})
    with pytest.raises(ConfigError, match="inerf method's own options"):
        get_method("inerf", MethodContext(options={"bogus": 1}, model_path=None))


def test_bad_model_files_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="needs a scene NeRF"):
        get_method("inerf", MethodContext())
    with pytest.raises(ConfigError, match="missing"):
        get_method("inerf", MethodContext(model_path=tmp_path / "none.pt"))
    p = tmp_path / "model.pt"
    torch.save({"format": "nerfels-model", "version": 1}, p)
    with pytest.raises(ConfigError, match="is not a scene NeRF"):
        get_method("inerf", MethodContext(model_path=p))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A 16-frame 160 x 120 synthetic room and a scene NeRF trained on it for 300 steps (~10 s)."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.render import DecoderConfig, RenderConfig
    from nerfels.render.scene_nerf import SceneNerfConfig
    from nerfels.train.autodecoder import fit
    from nerfels.train.scene import FrameSet, SceneTrainConfig, SceneTrainer, save_scene_checkpoint, scene_bounds

    root = tmp_path_factory.mktemp("inerf_scene")
    write_synthetic_sequence(root / "seq", SynthConfig(frames=16, width=160, height=120), progress=False, workers=1)
    from nerfels.data import open_sequence

    seq = open_sequence(root / "seq")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        frames = [seq[i] for i in range(len(seq))]
        model = SceneNerfConfig(decoder=DecoderConfig(code_dim=1, width=64, depth=3, skips=(0,), view_width=32,
                                                      n_freqs_xyz=6, n_freqs_dir=2),
                                render=RenderConfig(n_coarse=16, n_fine=0))
        cfg = SceneTrainConfig(model=model, batch_rays=256, lr=5e-3, iters=300, downsample=2)
        trainer = SceneTrainer(cfg, scene_bounds(frames))
        fit(trainer, FrameSet.from_frames(frames, 2), progress=False)
        save_scene_checkpoint(root / "scene_nerf.pt", trainer)
    finally:
        torch.set_num_threads(before)
    return seq, root / "scene_nerf.pt"


def test_method_end_to_end_on_a_trained_scene_nerf(scene):
    seq, path = scene
    ref, query = seq[0], seq[2]
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        method = get_method("inerf", MethodContext(features="gt", keypoint_noise_px=2.0, model_path=path, seed=0,
                                                   options={"preset": "cpu", "iters": "40", "batch_rays": "256"}))
        rec = Recorder()
        res = method.estimate(ref, query, [rec])
        pnp = get_method("pnp", MethodContext(features="gt", keypoint_noise_px=2.0, seed=0)).estimate(ref, query)
    finally:
        torch.set_num_threads(before)
    assert res.status == "ok" and np.isfinite(res.T_query_ref).all()
    np.testing.assert_allclose(res.T_query_ref_init, pnp.T_query_ref)  # the same PnP start as the pnp method
    assert set(res.seconds) >= {"features", "pnp", "interest", "inerf"}
    assert res.extras["iterations"] == 40 and res.extras["it_per_s"] > 0
    assert res.extras["n_interest_pixels"] > 0
    steps = rec.steps("inerf")
    assert len(steps) == 41 and steps[0].step == 0
    np.testing.assert_allclose(steps[0].T_query_ref, pnp.T_query_ref)
    assert not np.allclose(res.T_query_ref, res.T_query_ref_init)  # the NeRF moved the pose
    T_gt = np.linalg.inv(query.T_world_cam) @ ref.T_world_cam
    t_pnp, r_pnp = (float(e) for e in pose_errors(torch.as_tensor(pnp.T_query_ref), torch.as_tensor(T_gt)))
    t, r = (float(e) for e in pose_errors(torch.as_tensor(res.T_query_ref), torch.as_tensor(T_gt)))
    # A NeRF trained for seconds is blurry: iNeRF moves the pose but does not improve it
    # reliably (measured from 1.48 deg / 9.1 cm: 2.67 deg / 8.0 cm after 40 steps on a
    # 600-step NeRF, 6.7 deg / 5.3 cm on this 300-step one) -- the paper's point about
    # equal-capacity scene NeRFs; the exact-renderer test above checks convergence.
    # Here only: it stays in the neighbourhood of the start.
    assert r < r_pnp + 10.0 and t < t_pnp + 0.2, (r_pnp, t_pnp, r, t)

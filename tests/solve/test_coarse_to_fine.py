"""Coarse to fine for the photometric term (``JointConfig.blur_sigmas``, issue 11):
``blur_rgb``, the level schedule of both solvers, its events, its basin on the planar
wall, bit identity of the empty schedule, and the option's errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.geometry.camera import PinholeCamera
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.methods import MethodContext, get_method
from nerfels.solve.blur import blur_rgb
from nerfels.solve.events import Recorder
from nerfels.solve.joint import JointConfig, perturb_pose, refine_pose
from nerfels.solve.patches import PlanarPatches, image_tensor

# LM on the noise-model objective, photometric term only: the keypoints (exact here)
# would otherwise pull every start home and hide the photometric basin.
LM_PHOTO = dict(solver="lm", weighting="noise", lambda_photo=1.0, iters=30, reprojection=False)
SCHEDULE = (8.0, 4.0, 2.0, 0.0)


class Wall:
    """Six planar 32 x 32 patches on the analytic wall, at any blur of both images."""

    def __init__(self, pair):
        self.pair = pair
        self.xy, self.X, self.xq, _ = pair.matches(6, 0.0, 0)
        self.cam = PinholeCamera.from_K(pair.ref.K, pair.ref.width, pair.ref.height)

    def model(self, sigma: float) -> PlanarPatches:
        return PlanarPatches(image_tensor(blur_rgb(self.pair.ref.rgb, sigma)), self.xy, self.X[:, 2], self.cam,
                             self.cam, 32)

    def inputs(self, sigma: float):
        return image_tensor(blur_rgb(self.pair.query.rgb, sigma)), self.model(sigma)

    def refine(self, T0, config: JointConfig, observers=()):
        return refine_pose(T0, self.X, self.xq, self.cam, image_tensor(self.pair.query.rgb), self.model(0.0), config,
                           observers, level_inputs=self.inputs)


@pytest.fixture(scope="module")
def wall(wall_pair):
    return Wall(wall_pair)


def test_blur_rgb_against_its_definition():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    np.testing.assert_array_equal(blur_rgb(img, 0.0), img / 255.0)  # sigma 0: the float image itself
    flat = np.full((30, 30, 3), 0.25)
    np.testing.assert_allclose(blur_rgb(flat, 3.0), flat, atol=1e-15)
    # An impulse far from the border spreads into the normalised Gaussian: unit mass,
    # variance sigma^2 along each axis (up to the 4-sigma truncation), channels apart.
    delta = np.zeros((81, 81, 3))
    delta[40, 40, 1] = 1.0
    out = blur_rgb(delta, 2.5)
    assert out[..., 0].max() == 0 and out[..., 2].max() == 0
    assert math.isclose(out[..., 1].sum(), 1.0, rel_tol=1e-12)
    d = np.arange(81) - 40.0
    assert math.isclose((out[..., 1].sum(0) * d**2).sum(), 2.5**2, rel_tol=1e-3)
    assert math.isclose(out[40, 40, 1], 1 / (2 * math.pi * 2.5**2), rel_tol=1e-3)
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match="blur sigma"):
            blur_rgb(img, bad)


def test_blur_schedule_widens_the_photometric_basin(wall, one_torch_thread):
    """A start 6 degrees off (about 27 px of image motion at the patches) that LM on the
    sharp images leaves in a wrong basin converges with blurs 8, 4, 2, 0 px."""
    T0 = perturb_pose(wall.pair.T_gt, 0.0, 6.0, 5)
    sharp = wall.refine(T0, JointConfig(**LM_PHOTO))
    coarse = wall.refine(T0, JointConfig(**LM_PHOTO, blur_sigmas=SCHEDULE))
    t_s, r_s = pose_errors_np(sharp.T_query_ref, wall.pair.T_gt)
    t_c, r_c = pose_errors_np(coarse.T_query_ref, wall.pair.T_gt)
    print(f"sharp {t_s:.4f} m {r_s:.3f} deg; coarse to fine {t_c:.4f} m {r_c:.3f} deg")
    assert sharp.status == coarse.status == "ok"
    assert t_s > 0.8 and r_s > 15.0, (t_s, r_s)  # measured: 1.2536 m, 25.74 deg (drifted off the wall's texture)
    assert t_c < 0.003 and r_c < 0.05, (t_c, r_c)  # measured: 0.0016 m, 0.029 deg (the sharp optimum)
    levels = coarse.info["levels"]
    assert [e["sigma"] for e in levels] == list(SCHEDULE)
    # The noise scales are re-estimated per level: the colour noise falls with the error.
    photo = [e["sigma_photo"] for e in levels]
    assert photo[0] > photo[1] >= photo[-1] and photo[-1] == JointConfig().sigma_photo_min
    # Each LM level ran to convergence or its cap; the steps run on across the levels.
    starts = [e["start_step"] for e in levels]
    assert starts[0] == 0 and all(0 < b - a <= LM_PHOTO["iters"] for a, b in zip(starts, starts[1:]))
    np.testing.assert_array_equal(np.unique(coarse.history["level"], return_index=True)[1], starts)


@pytest.mark.parametrize("solver", ["adam", "lm"])
def test_empty_or_unblurred_schedule_is_bit_identical(wall, solver, one_torch_thread):
    """``blur_sigmas=()`` is the run without the option, and a single level at sigma 0
    (the images as given, a fresh optimiser state at step 0) changes no bit either."""
    T0 = perturb_pose(wall.pair.T_gt, 0.02, 1.0, 3)
    base = dict(solver=solver, iters=12) if solver == "lm" else dict(iters=15, lambda_photo=1e4)
    rec = Recorder()
    plain = wall.refine(T0, JointConfig(**base), [rec])
    empty = wall.refine(T0, JointConfig(**base, blur_sigmas=()))
    one = wall.refine(T0, JointConfig(**base, blur_sigmas=(0.0,)))
    for other in (empty, one):
        np.testing.assert_array_equal(other.T_query_ref, plain.T_query_ref)
        for key in plain.history:
            np.testing.assert_array_equal(other.history[key], plain.history[key])
    assert "level" not in plain.history and "levels" not in plain.info
    assert all(s.level is None for s in rec.steps("refine"))
    np.testing.assert_array_equal(one.history["level"], np.zeros(len(plain.history["total"])))


def test_adam_gives_each_level_a_share_and_emits_the_level(wall, tmp_path, one_torch_thread):
    T0 = perturb_pose(wall.pair.T_gt, 0.02, 1.0, 5)
    rec = Recorder()
    res = wall.refine(T0, JointConfig(iters=20, lambda_photo=1e4, blur_sigmas=SCHEDULE), [rec])
    # Level l ends after update round(20 (l + 1) / 4): 5 updates each, the final pose at level 3.
    want = [0] * 5 + [1] * 5 + [2] * 5 + [3] * 6
    np.testing.assert_array_equal(res.history["level"], want)
    assert [s.level for s in rec.steps("refine")] == want
    assert [s.step for s in rec.steps("refine")] == list(range(21))
    assert res.iterations == 20 and [e["start_step"] for e in res.info["levels"]] == [0, 5, 10, 15]
    # The lr schedule runs on over the levels.
    np.testing.assert_allclose(res.history["lr"], [JointConfig().lr_at(k) for k in range(20)], rtol=0, atol=0)
    # The level survives a save and load of the recording.
    again = Recorder.load(rec.save(tmp_path / "run.npz"))
    assert [s.level for s in again.steps("refine")] == want
    # Each level's loss is at its own blur: the first step of level 1 sits at level 0's
    # last pose, yet its photometric error differs (another image pair).
    assert res.history["photometric"][5] != res.history["photometric"][4]


def test_bad_schedules_are_config_errors_naming_the_option(wall):
    for bad in ((-1.0,), (4.0, math.nan), (math.inf,), [4.0, 0.0], (True,), ("4",)):
        with pytest.raises(ConfigError, match="blur_sigmas"):
            JointConfig(blur_sigmas=bad)
    for bad in ("4,-1,0", "4,nan", "4,x"):
        with pytest.raises(ConfigError, match="blur_sigmas"):
            get_method("planar", MethodContext(features="gt", options={"blur_sigmas": bad}))
    # A patch model that cannot be rebuilt on blurred images: one line, before any step.
    with pytest.raises(ConfigError, match="blur_sigmas.*level_inputs"):
        refine_pose(wall.pair.T_gt, wall.X, wall.xq, wall.cam, image_tensor(wall.pair.query.rgb), wall.model(0.0),
                    JointConfig(blur_sigmas=(2.0, 0.0)))


def test_a_schedule_has_at_most_eight_levels():
    """Each level is a whole solve (as each secant stage, ``lm_fd_schedule``, whose 10000 ran
    past 3 minutes): 8 (``BLUR_LEVELS_MAX``) is far above the studies' 4 and refused at 9
    before anything runs, through the option as typed too, said by its count."""
    from nerfels.solve.joint import BLUR_LEVELS_MAX

    assert BLUR_LEVELS_MAX == 8
    assert len(JointConfig(blur_sigmas=(1.0,) * 8).blur_sigmas) == 8
    with pytest.raises(ConfigError, match=r"blur_sigmas must be a tuple of at most 8 finite numbers"):
        JointConfig(blur_sigmas=(1.0,) * 9)
    with pytest.raises(ConfigError, match=r"blur_sigmas must be a tuple of at most 8") as e:
        get_method("planar", MethodContext(features="gt", options={"blur_sigmas": ",".join(["1"] * 10000)}))
    assert str(e.value).endswith("got 10000") and len(str(e.value)) < 200  # not the 10000 values on one line


def test_method_option_blurs_both_frames_through_one_function(wall):
    m = get_method("planar", MethodContext(features="gt", options={"blur_sigmas": "4, 2,1,0", "patch_size": 8}))
    assert m.joint.blur_sigmas == (4.0, 2.0, 1.0, 0.0)
    assert get_method("planar", MethodContext(features="gt", options={"blur_sigmas": ""})).joint.blur_sigmas == ()
    from nerfels.methods.refine import SelectedKeypoints

    chosen = SelectedKeypoints(np.arange(6), wall.xy, wall.X, wall.X[:, 2], wall.xq, wall.cam, wall.cam)
    image, model = m.level_inputs(wall.pair.ref, wall.pair.query, chosen)(2.0)
    np.testing.assert_array_equal(image.numpy(), image_tensor(blur_rgb(wall.pair.query.rgb, 2.0)).numpy())
    want = PlanarPatches(image_tensor(blur_rgb(wall.pair.ref.rgb, 2.0)), wall.xy, wall.X[:, 2], wall.cam, wall.cam, 8)
    np.testing.assert_array_equal(model.ref_colour.numpy(), want.ref_colour.numpy())
    assert model.size == 8


def test_a_schedule_never_returns_a_pose_above_the_starts_finest_cost(wall, one_torch_thread):
    """A coarse level that pulls the pose away (here its query image is shifted by 20 px,
    a stand-in for a blurred objective whose minimum lies elsewhere) and a finest level
    too short to come back: the run returns the start, whose finest-level cost is lower."""
    T0 = wall.pair.T_gt.copy()

    def shifted_inputs(sigma: float):
        image, model = wall.inputs(sigma)
        return (image.roll(20, dims=1) if sigma > 0 else image), model

    config = JointConfig(**{**LM_PHOTO, "iters": 2}, blur_sigmas=(2.0, 0.0))
    res = refine_pose(T0, wall.X, wall.xq, wall.cam, image_tensor(wall.pair.query.rgb), wall.model(0.0), config,
                      level_inputs=shifted_inputs)
    assert res.status == "ok" and "above the start's" in res.message, res.message
    np.testing.assert_array_equal(res.T_query_ref, T0)
    assert res.returned_step == 0

"""The ``pnp`` method end to end on a synthetic textured scene with analytic depth."""

from __future__ import annotations

import zlib

import numpy as np
import pytest
from scipy.ndimage import map_coordinates
from scipy.spatial.transform import Rotation

from nerfels.data.frame import Frame
from nerfels.errors import ConfigError
from nerfels.features.base import Keypoints, PairMatches
from nerfels.geometry.numpy_ops import pose_errors_np, relative_pose, transform_points_np
from nerfels.methods import MethodContext, PoseResult, get_method
from nerfels.data.pairs import pair_seed
from nerfels.methods.pnp import PnPMethod, _split_options
from nerfels.pose.lift import LiftConfig
from nerfels.pose.pnp import PnPConfig

W, H = 320, 240
K = np.array([[262.5, 0.0, 159.5], [0.0, 262.5, 119.5], [0.0, 0.0, 1.0]])

# A textured wall at z = 3 m behind a slanted rectangular panel about 2 m away (world =
# reference camera at the origin, looking along +z); the panel's outline is a depth
# edge.  Each plane: (unit normal n, a point c on it, in-plane unit axes e1, e2, half
# extents along them or inf).
_N2 = np.array([0.4, -0.2, 1.0]) / np.linalg.norm([0.4, -0.2, 1.0])
_E1 = np.cross([0.0, 1.0, 0.0], _N2) / np.linalg.norm(np.cross([0.0, 1.0, 0.0], _N2))
PLANES = [
    (np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 3.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
     (np.inf, np.inf)),
    (_N2, np.array([0.35, 0.1, 2.0]), _E1, np.cross(_N2, _E1), (0.45, 0.35)),
]


def _texture() -> np.ndarray:
    from skimage import data

    return data.astronaut().astype(np.float64)  # [512, 512, 3] with plenty of corners


def render(T_world_cam: np.ndarray, name: str) -> Frame:
    """Frame of the two-plane scene: exact z-depth by ray-plane intersection, texture by
    bilinear lookup of the hit's in-plane coordinates (texture pixel = 4 mm)."""
    tex = _texture()
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    dirs = rays_cam @ R.T  # [H, W, 3] world directions; ray parameter = camera z
    depth = np.full((H, W), np.inf)
    coords = np.zeros((H, W, 2))
    for k, (n, c, e1, e2, (h1, h2)) in enumerate(PLANES):
        s = (n @ c - n @ o) / (dirs @ n)
        p = o + s[..., None] * dirs
        a1, a2 = (p - c) @ e1, (p - c) @ e2  # in-plane coordinates
        hit = (s > 0.1) & (s < depth) & (np.abs(a1) <= h1) & (np.abs(a2) <= h2)
        # Offset the panel's texture so that it does not repeat the wall's.
        coords[hit] = np.stack([a2[hit], a1[hit]], -1) / 0.004 + 256.0 + 131.0 * k
        depth[hit] = s[hit]
    rgb = np.stack([map_coordinates(tex[..., c], coords.transpose(2, 0, 1), order=1, mode="wrap") for c in range(3)], -1)
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    return Frame(name=name, rgb=np.clip(rgb, 0, 255).astype(np.uint8), depth=depth, K=K.copy(), T_world_cam=T_world_cam)


def query_pose() -> np.ndarray:
    """The query camera: 25 cm to the right, 10 cm forward, turned 8 degrees left."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("yx", [-8.0, 3.0], degrees=True).as_matrix()
    T[:3, 3] = [0.25, -0.05, 0.1]
    return T


@pytest.fixture(scope="module")
def pair() -> tuple[Frame, Frame, np.ndarray]:
    ref = render(np.eye(4), "ref-000")
    query = render(query_pose(), "query-001")
    return ref, query, relative_pose(ref.T_world_cam, query.T_world_cam)


class ExactMatches:
    """Test double of a feature pipeline: a grid of reference pixels and their exact
    projections in the query (through the analytic depth), plus seeded query noise."""

    name = "exact"

    def __init__(self, noise_px: float = 0.0, n_outliers: int = 0, step: int = 8, limit: int | None = None):
        self.noise_px, self.n_outliers, self.step, self.limit = noise_px, n_outliers, step, limit
        self.seen_seeds: list[int] = []

    def extract(self, frame: Frame) -> Keypoints:
        """A regular grid of pixel centres every ``step`` pixels."""
        v, u = np.mgrid[2 : frame.height - 2 : self.step, 2 : frame.width - 2 : self.step].reshape(2, -1)
        xy = np.stack([u, v], -1).astype(np.float64)[: self.limit]
        return Keypoints(xy=xy, scores=np.ones(len(xy), np.float32), descriptors=np.zeros((len(xy), 0), np.float32))

    def match_pair(self, ref: Frame, query: Frame, rng: np.random.Generator) -> PairMatches:
        self.seen_seeds.append(int(rng.integers(2**31)))
        xy_ref = self.extract(ref).xy
        z = ref.depth[xy_ref[:, 1].astype(int), xy_ref[:, 0].astype(int)].astype(np.float64)
        X_ref = np.concatenate([xy_ref, np.ones((len(xy_ref), 1))], -1) @ np.linalg.inv(ref.K).T * z[:, None]
        X_q = transform_points_np(relative_pose(ref.T_world_cam, query.T_world_cam), X_ref)
        uvw = X_q @ query.K.T
        xy_q = uvw[:, :2] / uvw[:, 2:] + rng.normal(0, self.noise_px, (len(xy_ref), 2))
        xy_q[: self.n_outliers] = rng.uniform([0, 0], [W - 1, H - 1], (min(self.n_outliers, len(xy_q)), 2))
        m = len(xy_ref)

        def kp(xy):
            return Keypoints(xy=xy, scores=np.ones(m, np.float32), descriptors=np.zeros((m, 0), np.float32))

        idx = np.arange(m)
        return PairMatches(kp(xy_ref), kp(xy_q), idx, idx, np.ones(m, np.float32))


def test_exact_matches_recover_pose(pair):
    ref, query, T_gt = pair
    method = PnPMethod(ExactMatches(), PnPConfig(), LiftConfig())
    res = method.estimate(ref, query)
    assert isinstance(res, PoseResult) and res.status == "ok", res.reason
    t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
    assert r_err < 1e-5 and t_err < 1e-6
    assert set(res.seconds) == {"features", "pnp"} and all(s >= 0 for s in res.seconds.values())
    # Grid keypoints on the panel's outline (2x2 cell spanning panel and wall) are rejected.
    assert res.extras["lift"]["depth_discontinuity"] > 0
    assert res.extras["n_valid_depth"] == res.n_inliers < res.n_matches
    assert res.extras["solver"] == "poselib"


def test_noisy_matches_with_outliers(pair):
    ref, query, T_gt = pair
    method = PnPMethod(ExactMatches(noise_px=1.0, n_outliers=300), PnPConfig(solver="opencv"), seed=3)
    res = method.estimate(ref, query)
    assert res.status == "ok", res.reason
    t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
    assert r_err < 0.2 and t_err < 0.02
    assert res.n_inliers < res.extras["n_valid_depth"] - 250  # the 300 outliers are out


def test_per_pair_seed_is_stable_and_drives_features():
    # The documented formula, independent of evaluation order.
    assert pair_seed(0, "a", "b") == zlib.crc32(b"0:a:b") == pair_seed(0, "a", "b")
    assert pair_seed(0, "a", "b") != pair_seed(0, "b", "a") != pair_seed(1, "a", "b")
    ref = render(np.eye(4), "r")
    query = render(query_pose(), "q")
    pipe = ExactMatches(noise_px=1.0)
    method = PnPMethod(pipe, seed=5)
    a = method.estimate(ref, query)
    method.estimate(render(np.eye(4), "other"), query)
    b = method.estimate(ref, query)
    assert pipe.seen_seeds[0] == pipe.seen_seeds[2] != pipe.seen_seeds[1]
    np.testing.assert_array_equal(a.T_query_ref, b.T_query_ref)
    assert a.extras["pair_seed"] == pair_seed(5, "r", "q")


def test_failed_pnp_is_a_failed_result_not_an_exception(pair):
    ref, query, _ = pair
    res = PnPMethod(ExactMatches(limit=4)).estimate(ref, query)
    assert res.status == "failed" and res.T_query_ref is None
    assert "too few matches" in res.reason and res.n_matches == 4 and res.n_inliers == 0
    # All reference depth invalid: every match is dropped by lifting.
    blank = Frame(ref.name, ref.rgb, np.zeros_like(ref.depth), ref.K, ref.T_world_cam)
    res = PnPMethod(ExactMatches()).estimate(blank, query)
    assert res.status == "failed" and "0 usable" in res.reason
    assert res.extras["lift"]["invalid_depth"] == res.n_matches > 0
    # Pure outliers: RANSAC finds too few inliers.
    res = PnPMethod(ExactMatches(n_outliers=10**6), PnPConfig(min_inliers=30)).estimate(ref, query)
    assert res.status == "failed" and "too few inliers" in res.reason


def test_options_map_to_configs():
    pnp, lift, feat = _split_options(
        {"ransac_px": "8", "solver": "opencv", "refine": "false", "max_iterations": 500,
         "lift_interpolation": "nearest", "lift_max_relative_range": "0.1", "features_max_keypoints": 1024}
    )
    assert pnp == PnPConfig(ransac_px=8.0, solver="opencv", refine=False, max_iterations=500)
    assert lift == LiftConfig(interpolation="nearest", max_relative_range=0.1)
    assert feat == {"max_keypoints": 1024}
    with pytest.raises(ConfigError, match="unknown pnp option 'ransac'.*ransac_px"):
        _split_options({"ransac": 4})
    with pytest.raises(ConfigError, match="'seed'"):
        _split_options({"seed": 4})  # the seed comes from MethodContext.seed
    with pytest.raises(ConfigError, match="'max_iterations': expected an integer, got '1.5'"):
        _split_options({"max_iterations": "1.5"})
    with pytest.raises(ConfigError, match="'refine': expected true or false"):
        _split_options({"refine": "maybe"})
    with pytest.raises(ConfigError, match="solver"):
        _split_options({"solver": "ransac"})


def test_registered_method_with_gt_features(pair):
    ref, query, T_gt = pair
    method = get_method("pnp", MethodContext(features="gt", keypoint_noise_px=1.0, seed=0))
    res = method.estimate(ref, query)
    assert res.status == "ok", res.reason
    t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
    assert r_err < 0.3 and t_err < 0.03
    assert res.n_inliers >= 20


def test_registered_method_with_sift(pair):
    ref, query, T_gt = pair
    method = get_method("pnp", MethodContext(features="sift", options={"ransac_px": 4}))
    res = method.estimate(ref, query)
    assert res.status == "ok", res.reason
    t_err, r_err = pose_errors_np(res.T_query_ref, T_gt)
    assert r_err < 0.5 and t_err < 0.05
    assert res.n_inliers >= 30


def test_keypoint_noise_needs_a_noise_preset():
    with pytest.raises(ConfigError, match="keypoint_noise_px=1 needs a feature preset"):
        get_method("pnp", MethodContext(features="sift", keypoint_noise_px=1.0))
    with pytest.raises(ConfigError, match="unknown feature preset"):
        get_method("pnp", MethodContext(features="surf"))


def test_real_hololens_pair_with_sift(shared_data):
    """A real pair 4 capture frames apart: SIFT + PnP lands within the sensor's error floor
    (measured 0.32 deg / 2.5 cm; HoloLens depth is sparse, so most matches lack depth)."""
    from nerfels.data.readers import open_sequence

    seq = open_sequence(shared_data / "hololens-000")
    ref, query = seq[10], seq[12]
    res = get_method("pnp", MethodContext(features="sift")).estimate(ref, query)
    assert res.status == "ok", res.reason
    t_err, r_err = pose_errors_np(res.T_query_ref, relative_pose(ref.T_world_cam, query.T_world_cam))
    assert r_err < 1.5 and t_err < 0.08
    assert res.n_inliers >= 15 and res.extras["lift"]["invalid_depth"] > 0


def test_large_pair_seeds_work_with_opencv(pair):
    """crc32 seeds use all 32 bits; OpenCV's RNG state is a C int (regression)."""
    ref, query, T_gt = pair
    names = [(f"r{i}", f"q{i}") for i in range(40)]
    big = next((r, q) for r, q in names if pair_seed(0, r, q) >= 2**31)
    a = Frame(big[0], ref.rgb, ref.depth, ref.K, ref.T_world_cam)
    b = Frame(big[1], query.rgb, query.depth, query.K, query.T_world_cam)
    res = PnPMethod(ExactMatches(noise_px=0.5), PnPConfig(solver="opencv")).estimate(a, b)
    assert res.status == "ok", res.reason
    assert pose_errors_np(res.T_query_ref, T_gt)[1] < 0.1


def test_feature_options_with_a_none_default_are_typed_by_their_annotation():
    # ``SiftConfig.resize_max: int | None = None``: argv gives '270', the preset needs 270.
    def resize_max(value):
        return get_method("pnp", MethodContext(features="sift", options={"features_resize_max": value})).pipeline.config.resize_max

    assert resize_max("270") == 270 and isinstance(resize_max("270"), int)
    assert resize_max(180) == 180
    assert resize_max("none") is None and resize_max("None") is None
    with pytest.raises(ConfigError, match="'features_resize_max': expected an integer, got '2.5'"):
        resize_max("2.5")
    with pytest.raises(ConfigError, match="resize_max must be None or an integer >= 16"):
        resize_max("8")  # typed, then the preset's own check
    # Fields with a non-None default keep their coercion.
    method = get_method("pnp", MethodContext(features="sift", options={"features_max_keypoints": "256"}))
    assert method.pipeline.config.max_keypoints == 256


def test_pnp_options_are_what_the_pnp_method_takes():
    """``pnp_options`` keeps the PnP, ``lift_*`` and ``features_*`` entries of a refining
    method's options; the ``pnp`` method accepts exactly those and refuses the rest."""
    from nerfels.errors import ConfigError
    from nerfels.methods import MethodContext, get_method
    from nerfels.methods.pnp import pnp_options

    opts = {"iters": 3, "ransac_px": 6, "lift_max_depth": 5.0, "features_max_keypoints": 500, "lift_nope": 1,
            "lambda_photo": 1.0, "features_": 2}
    kept = pnp_options(opts)
    assert kept == {"ransac_px": 6, "lift_max_depth": 5.0, "features_max_keypoints": 500}
    get_method("pnp", MethodContext(features="gt", options={k: v for k, v in kept.items()
                                                            if not k.startswith("features_")}))
    for k in set(opts) - set(kept):
        with pytest.raises(ConfigError, match="unknown pnp option"):
            get_method("pnp", MethodContext(features="gt", options={k: opts[k]}))


def test_a_refining_method_takes_the_pnp_solver_as_pnp_solver(pair):
    """In a refining method ``solver`` is the refinement's (JointConfig.solver); its PnP
    stage's solver is ``pnp_solver``, and ``pnp_options`` hands a ``pnp`` run exactly the
    PnP side, so ``compare --option solver=lm`` no longer builds a PnP with solver 'lm'."""
    from nerfels.methods.pnp import pnp_options

    ref, query, T_gt = pair
    opts = {"solver": "lm", "pnp_solver": "opencv", "iters": 2}
    assert pnp_options(opts) == {"pnp_solver": "opencv"}
    pnp = get_method("pnp", MethodContext(features="gt", keypoint_noise_px=1.0, options=pnp_options(opts)))
    assert pnp.pnp_config.solver == "opencv"
    planar = get_method("planar", MethodContext(features="gt", keypoint_noise_px=1.0, options=opts))
    stages = planar.pnp.solve(ref, query)
    assert stages.pnp.solver == "opencv"
    np.testing.assert_array_equal(stages.pnp.T_query_ref, pnp.solve(ref, query).pnp.T_query_ref)
    with pytest.raises(ConfigError, match="both set the PnP solver"):
        get_method("pnp", MethodContext(features="gt", options={"solver": "opencv", "pnp_solver": "poselib"}))

"""``weighting=noise`` on a pair where some matches have no valid reference depth: the
PnP stage's ``refine_inliers`` index the matches with valid depth (as its ``inliers``
do), so the refinement must map them back to all matches (the real-data case; with
every depth valid the two index sets coincide)."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.features.base import Keypoints, PairMatches
from nerfels.geometry.numpy_ops import pose_errors_np
from nerfels.methods import MethodContext, get_method
from nerfels.methods.stages import GivenMatcher

from ..solve.conftest import make_wall_pair
from .test_refine_methods import WallMatches


class WallMatchesSomeUnlifted(WallMatches):
    """The wall's matches after ``n_out`` leading matches whose reference keypoints lie
    outside the image (no depth: the lifting marks them invalid)."""

    def __init__(self, pair, n_out: int, **kw):
        super().__init__(pair, **kw)
        self.n_out = n_out

    def match_pair(self, ref, query, rng):
        m = super().match_pair(ref, query, rng)
        out = np.stack([np.full(self.n_out, -40.0), np.linspace(10, 200, self.n_out)], -1)
        xy_ref = np.concatenate([out, m.kp_ref.xy]).astype(m.kp_ref.xy.dtype)
        xy_query = np.concatenate([out + 5.0, m.kp_query.xy]).astype(m.kp_query.xy.dtype)
        scores = np.concatenate([np.ones(self.n_out, np.float32), m.kp_ref.scores])

        def kp(p):
            return Keypoints(xy=p, scores=scores, descriptors=np.zeros((len(p), 0), np.float32))

        idx = np.arange(len(xy_ref))
        return PairMatches(kp(xy_ref), kp(xy_query), idx, idx, np.ones(len(xy_ref), np.float32))


@pytest.fixture(scope="module")
def wall():
    return make_wall_pair()


def test_noise_weighting_with_unlifted_matches_returns_the_pnp_pose(wall):
    opts = {"solver": "lm", "weighting": "noise", "lambda_photo": 0, "ransac_px": 12}
    matcher = GivenMatcher(WallMatchesSomeUnlifted(wall, n_out=7, n=40, noise_px=2.0))
    method = get_method("planar", MethodContext(features="gt", options=opts, matcher=matcher))
    res = method.estimate(wall.ref, wall.query)
    assert res.status == "ok", res.reason
    assert res.extras["n_valid_depth"] == 40  # the 7 leading matches were not lifted
    t, r = pose_errors_np(res.T_query_ref, res.T_query_ref_init)
    assert t < 1e-6 and np.deg2rad(r) < 1e-6, (t, r)

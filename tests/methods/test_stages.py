"""``nerfels.methods.stages``: the matcher stages and the initial-pose stage a method is
built with (``MethodContext.matcher`` / ``pnp_memo`` / ``initial_pose``), on exact ``gt`` matches of a
small synthetic sequence."""

from __future__ import annotations

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.methods import MethodContext, get_method
from nerfels.methods.pnp import FixedInitialPose, PerturbedPnP, PnPMethod
from nerfels.methods.memo import PnPMemo
from nerfels.methods.stages import GivenMatcher, PnPBasedMethod


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("stages")
    return open_sequence(write_synthetic_sequence(root / "seq", SynthConfig(frames=3, width=160, height=120),
                                                  progress=False))


class Counting:
    """The ``gt`` preset, counting its ``match_pair`` calls."""

    def __init__(self, pipeline):
        self.pipeline, self.name, self.calls = pipeline, pipeline.name, 0

    def extract(self, frame):
        return self.pipeline.extract(frame)

    def match_pair(self, ref, query, rng):
        self.calls += 1
        return self.pipeline.match_pair(ref, query, rng)


def test_a_memo_matches_each_pair_once(seq):
    """``PnPMemo`` as the matcher stage (what ``MatchOnce`` was): the same pair and
    generator state get the same object back; another pair or state computes."""
    from nerfels.features import get_features

    counting = Counting(get_features("gt", keypoint_noise_px=1.0))  # no config: keyed by its identity
    memo = PnPMemo()
    face = memo.wrap(counting)
    first = face.match_pair(seq[0], seq[1], np.random.default_rng(0))
    assert face.match_pair(seq[0], seq[1], np.random.default_rng(0)) is first and counting.calls == 1
    assert face.match_pair(seq[0], seq[1], np.random.default_rng(9)) is not first and counting.calls == 2
    assert face.match_pair(seq[1], seq[2], np.random.default_rng(0)) is not first and counting.calls == 3
    assert memo.wrap(Counting(counting.pipeline)).match_pair(seq[0], seq[1], np.random.default_rng(0)) is not first

    # built into a method: its PnP stage solves with the matches computed once
    memo = PnPMemo()
    method = get_method("pnp", MethodContext(features="gt", keypoint_noise_px=1.0, pnp_memo=memo))
    a = method.estimate(seq[0], seq[1])
    kept = memo.matches
    b = method.estimate(seq[0], seq[1])
    assert memo.matches is kept and a.n_matches == len(kept) and (memo.match_hits, memo.match_misses) == (1, 1)
    np.testing.assert_array_equal(a.T_query_ref, b.T_query_ref)
    plain = get_method("pnp", MethodContext(features="gt", keypoint_noise_px=1.0)).estimate(seq[0], seq[1])
    np.testing.assert_array_equal(a.T_query_ref, plain.T_query_ref)  # same seed, same matches, same pose


def test_given_matcher_and_initial_pose_are_composed_at_build(seq):
    from nerfels.features import get_features

    counting = Counting(get_features("gt"))
    T0 = np.eye(4)
    T0[:3, 3] = [0.05, 0.0, 0.0]
    ctx = MethodContext(features="gt", matcher=GivenMatcher(counting), initial_pose=T0,
                        options={"iters": 1, "init_perturb_m": 0.01})
    m = get_method("planar", ctx)
    assert isinstance(m, PnPBasedMethod)
    assert isinstance(m.pnp, FixedInitialPose) and isinstance(m.pnp.pnp, PerturbedPnP)  # the given pose outermost
    assert isinstance(m.pnp.pnp.pnp, PnPMethod) and m.pnp.pnp.pnp.pipeline is counting
    res = m.estimate(seq[0], seq[1])
    assert res.status == "ok" and counting.calls == 1
    np.testing.assert_array_equal(res.T_query_ref_init, T0)
    assert res.extras["init_perturbation"]["translation_m"] == 0.01  # the stage below still reports its move
    # neither field takes part in equality (nor in the harness's written config)
    assert ctx == MethodContext(features="gt", options={"iters": 1, "init_perturb_m": 0.01})
    with pytest.raises(ConfigError, match="method 'pnp' has no PnP stage"):
        get_method("pnp", MethodContext(features="gt", initial_pose=T0))


def test_a_failed_pnp_is_a_failed_pair_through_the_template(seq):
    """The base's opening: PnP's failure reason and counts, no refinement stage run."""
    from nerfels.features import get_features

    class Few(Counting):
        def match_pair(self, ref, query, rng):
            m = super().match_pair(ref, query, rng)
            return type(m)(m.kp_ref, m.kp_query, m.idx_ref[:3], m.idx_query[:3], m.scores[:3])

    m = get_method("planar", MethodContext(features="gt", matcher=GivenMatcher(Few(get_features("gt")))))
    res = m.estimate(seq[0], seq[1])
    assert res.status == "failed" and "too few matches" in res.reason
    assert res.n_matches == 3 and set(res.seconds) == {"features", "pnp"} and res.T_query_ref_init is None


def test_the_refinement_stage_is_composed_at_build_and_is_the_joint_solve(seq):
    """``planar``'s refinement stage carries the options' JointConfig, and its ``refine``
    is ``refine_pose`` from the PnP pose over the inliers against the method's patch
    model, bit for bit, as ``estimate`` returns it."""
    from nerfels.geometry.camera import PinholeCamera
    from nerfels.methods.refine import JointRefinement, SelectedKeypoints
    from nerfels.solve.joint import refine_pose
    from nerfels.solve.patches import image_tensor
    from nerfels.solve.selection import select_keypoints

    m = get_method("planar", MethodContext(features="gt", options={"preset": "paper", "iters": 3, "lambda_photo": 50}))
    assert isinstance(m.refinement, JointRefinement) and m.joint is m.refinement.joint
    assert (m.joint.iters, m.joint.lambda_photo) == (3, 50.0)
    with pytest.raises(AttributeError):
        m.joint = m.joint.replace(iters=1)  # the stage is chosen at build, not rewired
    ref, query = seq[0], seq[1]
    st = m.pnp.solve(ref, query)
    mt = st.matches
    sel = select_keypoints(mt.xy_ref, mt.kp_ref.scores[mt.idx_ref], st.inliers, ref.width, ref.height, m.selection)
    cam_ref = PinholeCamera.from_K(ref.K, ref.width, ref.height)
    cam_query = PinholeCamera.from_K(query.K, query.width, query.height)
    chosen = SelectedKeypoints(sel, mt.xy_ref[sel], st.lifted.points[sel], st.lifted.depth[sel], mt.xy_query[sel],
                               cam_ref, cam_query)
    staged = m.refinement.refine(st, query, m.patches.build(ref, query, chosen))
    direct = refine_pose(st.pnp.T_query_ref, st.lifted.points[st.inliers], mt.xy_query[st.inliers], cam_query,
                         image_tensor(query.rgb), m.patches.build(ref, query, chosen), m.joint)
    assert staged.iterations == direct.iterations == 3
    assert not np.array_equal(staged.T_query_ref, st.pnp.T_query_ref)  # it moved: three real steps
    np.testing.assert_array_equal(staged.T_query_ref, direct.T_query_ref)
    np.testing.assert_array_equal(m.estimate(ref, query).T_query_ref, staged.T_query_ref)


def test_a_capture_holds_no_result_of_an_earlier_pair_when_a_refinement_raises():
    """``RefinementCapture`` records each refinement's inputs and result; when one raises,
    its ``result`` is None, not the earlier pair's (a caller that studies the objective
    afterwards would read another pair's answer; session 7's plant, left unclosed until
    session 17)."""
    from nerfels.methods.stages import RefinementCapture

    class Stage:
        joint = "joint"

        def __init__(self):
            self.calls = 0

        def refine(self, st, query, patch_model, observers=(), level_inputs=None):
            self.calls += 1
            if self.calls == 2:
                raise RuntimeError("the second pair's refinement fails")
            return f"result of {query}"

    cap = RefinementCapture()
    stage = cap.wrap(Stage())
    assert stage.refine("st-a", "a", "patches-a") == "result of a"
    assert (cap.st, cap.query, cap.patch_model, cap.result) == ("st-a", "a", "patches-a", "result of a")
    with pytest.raises(RuntimeError, match="second pair"):
        stage.refine("st-b", "b", "patches-b")
    assert (cap.st, cap.query, cap.patch_model, cap.result) == ("st-b", "b", "patches-b", None)

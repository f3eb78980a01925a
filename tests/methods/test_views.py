"""The ``nerfels`` method's ``inversion_views`` option (``nerfels.methods.nerfels.ViewSource``,
docs/results.md §3.83) on a pair of the tiny room: the frames of each Nerfel are reported and
never the query's neighbourhood, the option is refused without its dataset, and one view is
the method as without the option."""

import numpy as np
import pytest

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_the_method_fits_its_nerfels_to_other_frames_never_the_query(nerfels_scene):
    """``--option inversion_views=3`` on a pair of the room: each Nerfel's frames are listed in
    ``extras["inversion_views"]`` (the reference first), none is the query or within
    ``inversion_views_exclude`` of it, some Nerfel has another view, and observers still see
    one inversion stage per Nerfel; without ``inversion_views_dataset`` the option is refused,
    and ``inversion_views=1`` is the method as without the option, bit for bit."""
    from nerfels.data.readers import open_sequence
    from nerfels.errors import ConfigError
    from nerfels.methods import MethodContext, get_method
    from nerfels.solve.events import Recorder, StageStart

    seq = open_sequence(nerfels_scene.seq)
    ref, query = seq[0], seq[1]
    fast = {"preset": "paper", "iters": 5, "inversion_iters": 4, "inversion_hypotheses": 2, "patch_size": 8}

    def method(**options):
        return get_method("nerfels", MethodContext(features="gt", keypoint_noise_px=1.0, seed=3,
                                                   model_path=nerfels_scene.model, options={**fast, **options}))

    with pytest.raises(ConfigError, match="inversion_views_dataset"):
        method(inversion_views=3)
    with pytest.raises(ConfigError, match="inversion_views"):
        method(inversion_views=0, inversion_views_dataset=str(nerfels_scene.seq))
    rec = Recorder()
    res = method(inversion_views=3, inversion_views_exclude=2, inversion_views_dataset=str(nerfels_scene.seq)
                 ).estimate(ref, query, observers=[rec])
    assert res.status == "ok", res.reason
    views = res.extras["inversion_views"]
    names = list(seq.names)
    assert len(views) == res.extras["n_selected"] and all(v[0] == ref.name and len(v) <= 3 for v in views)
    assert any(len(v) > 1 for v in views)
    assert all(abs(names.index(f) - names.index(query.name)) > 2 for v in views for f in v[1:])
    assert [e.stage for e in rec.events if isinstance(e, StageStart)].count("inversion") == len(views)
    plain, one = method().estimate(ref, query), method(inversion_views=1).estimate(ref, query)
    np.testing.assert_array_equal(plain.T_query_ref, one.T_query_ref)
    assert "inversion_views" not in one.extras

"""``nerfels.methods.refine``'s template: a patch model added as docs/architecture.md's
"Adding a patch model" shows (that very code, run here) is a method of its own with
per-pair fitting that emits events, and its pose is the joint solve against the patch
model it built, bit for bit."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from nerfels.methods import MethodContext, available_methods, get_method
from nerfels.solve.events import Recorder, StageEnd, StageStart

DOC = Path(__file__).resolve().parents[2] / "docs" / "architecture.md"


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("patch_source")
    return open_sequence(write_synthetic_sequence(root / "seq", SynthConfig(frames=3, width=160, height=120),
                                                  progress=False))


@pytest.fixture
def planar_gain():
    """The documented example, executed; the method unregistered afterwards."""
    import nerfels.methods as registry

    text = DOC.read_text()
    section = text[text.index("## Adding a patch model"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    namespace: dict = {"__name__": "planar_gain_example"}
    exec(compile(code, str(DOC), "exec"), namespace)
    yield namespace["PlanarGainSource"]
    registry._FACTORIES.pop("planar-gain", None)


def test_the_documented_patch_model_is_a_method_with_events_and_the_joint_solve(seq, planar_gain):
    from nerfels.geometry.camera import PinholeCamera
    from nerfels.methods.refine import PatchStage, RefineMethod, refine_from_pnp
    from nerfels.solve.patches import PlanarPatches, image_tensor

    assert "planar-gain" in available_methods()
    m = get_method("planar-gain", MethodContext(features="gt", keypoint_noise_px=1.0,
                                                options={"preset": "paper", "iters": 4, "patch_size": "8", "n_select": 4}))
    assert isinstance(m, RefineMethod) and isinstance(m.patches, planar_gain)
    assert m.patch_options == {"patch_size": 8} and m.joint.iters == 4 and m.selection.n_select == 4
    ref, query = seq[0], seq[1]
    rec = Recorder()
    res = m.estimate(ref, query, observers=[rec])
    assert res.status == "ok", res.reason
    # its own stage: timed apart from refine, its events before the refinement's
    assert set(res.seconds) == {"features", "pnp", "select", "fit-gain", "refine"}
    starts = [e.stage for e in rec.events if isinstance(e, StageStart)]
    assert starts == ["fit-gain", "refine"]
    end = next(e for e in rec.events if isinstance(e, StageEnd) and e.stage == "fit-gain")
    gain = res.extras["gain"]
    assert end.result["gain"] == gain and np.isfinite(gain) and gain > 0
    ex = res.extras
    assert ex["n_selected"] == len(ex["selected"]) == 4 and ex["iterations"] == 4
    assert ex["patch_options"] == {"patch_size": 8} and ex["joint_config"]["iters"] == 4
    # the template's pose is refine_from_pnp against the patch model the source builds
    st = m.pnp.solve(ref, query)
    chosen = m.patches.select(st, ref, query, m.selection, PatchStage.quiet(st))
    model = m.patches.build(ref, query, chosen, PatchStage.quiet(st))
    plain = PlanarPatches(image_tensor(ref.rgb), chosen.xy_ref, chosen.depth_ref, chosen.camera_ref,
                          chosen.camera_query, size=8)
    np.testing.assert_allclose(model.ref_colour.numpy(), gain * plain.ref_colour.numpy(), rtol=1e-12)
    cam = PinholeCamera.from_K(query.K, query.width, query.height)
    direct = refine_from_pnp(st, st.pnp.T_query_ref, m.joint, cam, image_tensor(query.rgb), model)
    assert not np.array_equal(direct.T_query_ref, st.pnp.T_query_ref)  # it moved
    np.testing.assert_array_equal(res.T_query_ref, direct.T_query_ref)


def test_its_options_are_checked_like_any_method_s(planar_gain):
    from nerfels.errors import ConfigError

    with pytest.raises(ConfigError, match="patch_size"):
        get_method("planar-gain", MethodContext(features="gt", options={"patch_size": "big"}))
    with pytest.raises(ConfigError, match="planar-gain method's own options.*patch_size"):
        get_method("planar-gain", MethodContext(features="gt", options={"bogus": 1}))

"""``nerfels.pipeline.options_per_method`` / ``prepare_compare``: a shared option goes
only to the compared methods that take it, and one none of them takes is an error
naming it (the Compare tab and ``nerfels record --method A --method B`` with the demo's
own options: ``preset=paper-real, inversion_crop_size=32``)."""

from __future__ import annotations

import pytest

from nerfels.errors import ConfigError
from nerfels.methods import MethodContext
from nerfels.pipeline import MethodSpec, open_pair, options_per_method, options_taken, prepare_compare


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from nerfels.data import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    root = tmp_path_factory.mktemp("opts")
    return open_sequence(write_synthetic_sequence(root / "seq", SynthConfig(frames=3, width=96, height=72),
                                                  progress=False))


def test_each_method_gets_the_options_it_takes():
    ctx = MethodContext(features="gt")
    demo = {"preset": "paper-real", "inversion_crop_size": "32", "iters": "5"}
    # no model is loaded to find out: the option check comes before it
    assert options_taken("nerfels", ctx, demo) == set(demo)
    split = options_per_method(["nerfels", "planar", "pnp"], ctx, demo)
    assert split == {"nerfels": demo, "planar": {"preset": "paper-real", "iters": "5"}, "pnp": {}}
    assert options_per_method(["planar", "colour"], ctx, {"patch_size": "8", "ransac_px": "6"}) == {
        "planar": {"patch_size": "8", "ransac_px": "6"}, "colour": {"ransac_px": "6"}}
    with pytest.raises(ConfigError, match=r"option 'inversion_crop_size': taken by none of the compared methods "
                                          r"\(planar, colour\)"):
        options_per_method(["planar", "colour"], ctx, {"inversion_crop_size": "32", "iters": "3"})
    with pytest.raises(ConfigError, match=r"options 'nope', 'zz': taken by none"):
        options_per_method(["planar"], ctx, {"nope": "1", "zz": "2"})


def test_prepare_compare_builds_each_method_with_its_own(seq):
    pair = open_pair(seq, "0", "1")
    spec = MethodSpec("planar", MethodContext(features="gt", options={"iters": "2", "patch_size": "8",
                                                                      "ransac_px": "6"}))
    runs = prepare_compare(pair, spec, ["planar", "colour", "pnp"])
    assert runs["planar"].spec.context.options == {"iters": "2", "patch_size": "8", "ransac_px": "6"}
    assert runs["colour"].spec.context.options == {"iters": "2", "ransac_px": "6"}
    assert runs["pnp"].spec.context.options == {"ransac_px": "6"}
    assert runs["planar"].method.joint.iters == runs["colour"].method.joint.iters == 2
    assert runs["colour"].method.pnp.pnp.pnp_config.ransac_px == 6.0
    bad = MethodSpec("planar", MethodContext(features="gt", options={"inversion_crop_size": "32"}))
    with pytest.raises(ConfigError, match="'inversion_crop_size': taken by none of the compared methods"):
        prepare_compare(pair, bad, ["planar", "colour", "pnp"])

"""A mistyped name is answered with its near miss (``nerfels.errors.did_you_mean``) in the
one-line error, wherever a user types one: an ``--option`` name (among PnP's and the
method's own, about a hundred), a closed-set option value, ``--method``, a ``--preset``
(``--option preset=`` and argparse's choices), ``--features`` and a feature option, and
the Python API's keywords.  Before session 18 each listed the valid names and suggested
none (docs/testing.md, "Session 18: outputs kept, near misses")."""

from __future__ import annotations

import pytest

from nerfels.cli import main
from nerfels.errors import NerfelsError


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """A 6-frame 64 x 48 synthetic room: the pair opens, then the method is built."""
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    return write_synthetic_sequence(tmp_path_factory.mktemp("near") / "S", SynthConfig(frames=6, width=64, height=48),
                                    progress=False)


def _line(capsys, argv) -> str:
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize("method, option, near", [
    ("planar", "n_selct=24", "'n_select'"),           # the one session 17 met: ~100 names, no hint
    ("planar", "lamda_photo=1", "'lambda_photo'"),
    ("planar", "ransac=8", "'ransac_px'"),            # a PnP option through a refining method
    ("nerfels", "inversion_iter=5", "'inversion_iters'"),
    ("pnp", "ransac_pxx=8", "'ransac_px'"),            # the pnp method alone
    ("planar", "solver=lmm", "'lm'"),                 # closed-set values
    ("planar", "brightness=patchh", "'patch'"),
    ("planar", "robust_photo=studentt", "'student-t'"),
    ("planar", "weighting=nois", "'noise'"),
    ("planar", "preset=nois", "'noise'"),             # a preset
    ("planar", "pnp_solver=opencvv", "'opencv'"),
    ("planar", "plane=frnto", "'fronto'"),
    ("nerfels", "renderer=bakd", "'baked'"),
])
def test_a_mistyped_option_names_its_near_miss(room, capsys, method, option, near):
    argv = ["solve", str(room), "--ref", "0", "--query", "1", "--method", method, "--features", "gt",
            "--option", option]
    if method == "nerfels":
        argv += ["--model", "demo"]
    err = _line(capsys, argv)
    assert f"(did you mean {near}" in err, err


def test_a_mistyped_method_features_and_feature_option(room, capsys):
    base = ["solve", str(room), "--ref", "0", "--query", "1"]
    assert "(did you mean 'planar'?)" in _line(capsys, [*base, "--method", "planr", "--features", "gt"])
    assert "(did you mean 'sift'" in _line(capsys, [*base, "--method", "pnp", "--features", "sfit"])
    err = _line(capsys, [*base, "--method", "pnp", "--features", "sift", "--option", "features_max_keypoint=64"])
    assert "(did you mean 'max_keypoints'?)" in err


def test_argparse_choices_name_the_near_miss(capsys):
    for argv, near in ((["train", "x", "--out", "y.pt", "--preset", "pape"], "'paper'"), (["evl"], "'eval'")):
        with pytest.raises(SystemExit) as exc:  # a usage error: argparse exits 2
            main(argv)
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 2 and len(err.splitlines()) == 1
        assert f"invalid choice: '{argv[-1]}'" in err and f"(did you mean {near}?)" in err


def test_a_name_far_from_every_valid_one_gets_no_guess(room, capsys):
    err = _line(capsys, ["solve", str(room), "--ref", "0", "--query", "1", "--method", "planar",
                         "--features", "gt", "--option", "zzzzqqq=1"])
    assert "unknown pnp option 'zzzzqqq'" in err and "did you mean" not in err
    assert "valid options:" in err  # the list is still there


def test_the_api_names_the_near_miss_of_a_keyword():
    import nerfels

    with pytest.raises(TypeError, match=r"solve_pair\(\) got an unexpected keyword argument 'modle' "
                                        r"\(did you mean 'model'\?\)") as exc:
        nerfels.solve_pair(None, method="planar", modle="demo")
    assert isinstance(exc.value, NerfelsError)  # caught either way
    with pytest.raises(TypeError, match=r"context\(\) .* 'feature' \(did you mean 'features'\?\)"):
        nerfels.context(feature="gt")
    with pytest.raises(TypeError, match=r"'thread' \(did you mean 'threads'\?\)"):
        nerfels.evaluate("d", [], thread=2)
    with pytest.raises(NerfelsError, match=r"unknown pnp option 'n_selct' \(did you mean 'n_select'\?\)"):
        from nerfels.methods import get_method

        get_method("planar", nerfels.context(features="gt", options={"n_selct": 24}))


def test_the_unknown_option_error_survives_a_worker_s_pickle():
    # an eval worker that cannot build its method hands the error back to the main process
    import pickle

    from nerfels.methods import get_method
    from nerfels.methods.base import MethodContext

    with pytest.raises(NerfelsError) as exc:
        get_method("planar", MethodContext(features="gt", options={"n_selct": 24}))
    again = pickle.loads(pickle.dumps(exc.value))
    assert type(again) is type(exc.value) and str(again) == str(exc.value)
    assert "(did you mean 'n_select'?)" in str(again)

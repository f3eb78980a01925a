"""Coarse-to-fine blur levels (``blur_sigmas``) need patches rebuilt on blurred frames; a
method whose patches are rendered (``nerfels``: ``PatchSource.blurred_levels = False``) is
refused when it is built, in one line, instead of failing every pair of a run with exit 0
(session 16's c2f16 found `eval --method nerfels --option blur_sigmas=4,2,1,0` did)."""

from __future__ import annotations

from pathlib import Path

import pytest

from nerfels.cli import main
from nerfels.errors import ConfigError
from nerfels.methods import MethodContext, get_method

MODEL = Path(__file__).resolve().parents[2] / "assets" / "demo" / "model.pt"


@pytest.mark.parametrize("sigmas", ["4,2,1,0", "0.5"])
def test_nerfels_refuse_a_blurred_level_when_built(sigmas):
    ctx = MethodContext(features="gt", model_path=MODEL, options={"blur_sigmas": sigmas})
    with pytest.raises(ConfigError, match=r"^nerfels option 'blur_sigmas': .* cannot") as e:
        get_method("nerfels", ctx)
    assert "\n" not in str(e.value)


def test_sharp_levels_and_cut_patches_are_still_accepted():
    # every level sharp: nothing to rebuild, so the Nerfels take it
    m = get_method("nerfels", MethodContext(features="gt", model_path=MODEL, options={"blur_sigmas": "0,0"}))
    assert m.refinement.joint.blur_sigmas == (0.0, 0.0)
    for name in ("planar", "simulated"):  # cut from the reference image: rebuilt per level
        m = get_method(name, MethodContext(features="gt", options={"blur_sigmas": "4,2,1,0"}))
        assert m.refinement.joint.blur_sigmas == (4.0, 2.0, 1.0, 0.0)


def test_eval_refuses_it_before_any_pair(tmp_path, capsys):
    from nerfels.data.pairs import PairRecord, write_pairs_csv
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    seq = tmp_path / "seq"
    write_synthetic_sequence(seq, SynthConfig(frames=3, width=96, height=72), progress=False)
    pairs = tmp_path / "pairs.csv"
    write_pairs_csv(pairs, [PairRecord("frame-000000", "frame-000001", 0.5, 10.0, 0.3)])
    out = tmp_path / "runs" / "c2f"
    argv = ["eval", str(seq), "--pairs", str(pairs), "--method", "nerfels", "--model", str(MODEL), "--features", "gt", "--no-progress",
            "--option", "blur_sigmas=4,2,1,0", "--out", str(out)]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "option 'blur_sigmas'" in err[0]
    assert not (tmp_path / "runs").exists()

"""``nerfels diagnose --fd-step H``: beside each pose's exact figures, the same with every
Jacobian a secant over +-H (``at.<pose>.secant``), on the tiny exact sequence of
tests/cli/test_diagnose.py.  Without ``--fd-step`` the file has no secant key and the
exact figures are the same with or without it (the secant does not touch the exact
path); at a tiny step the secant figures are the exact ones; over 4 mm the smooth
keypoint term's secant is its derivative to O(h^2); every secant shift is ``-H^+ g`` of
the secant gradient and Hessian beside it; the PNG carries the secant's words; a bad
step is one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfels.cli import main

from tests.cli.test_diagnose import ARGS, seq  # noqa: F401  (the module's sequence fixture)


def _run(seq, out, *extra):
    assert main(["diagnose", str(seq), *ARGS, "--start", "gt", *extra, "--out", str(out)]) == 0
    return json.loads((out / "diagnosis.json").read_text())


@pytest.fixture(scope="module")
def docs(seq, tmp_path_factory):  # noqa: F811
    base = tmp_path_factory.mktemp("diag-secant")
    return (_run(seq, base / "plain"), _run(seq, base / "tiny", "--fd-step", "1e-7"),
            _run(seq, base / "mm4", "--fd-step", "0.004"), base)


def _strip(d):
    if isinstance(d, dict):
        return {k: _strip(v) for k, v in d.items() if k != "secant"}
    if isinstance(d, list):
        return [_strip(v) for v in d]
    return d


def test_no_secant_without_the_flag_and_the_exact_figures_unchanged(docs):
    plain, tiny, mm4, _ = docs
    assert all("secant" not in plain["at"][k] for k in ("gt", "start", "final"))
    for doc in (tiny, mm4):
        assert json.dumps(_strip(doc["at"]), sort_keys=True) == json.dumps(plain["at"], sort_keys=True)
        assert doc["ratio"] == plain["ratio"] and doc["slices"] == plain["slices"]


def _close(a, b, rtol):
    a, b = np.asarray(a, float), np.asarray(b, float)
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * np.abs(b).max())


def test_a_tiny_step_is_the_exact_figures_and_4_mm_keeps_the_keypoints(docs):
    plain, tiny, mm4, _ = docs
    for k in ("gt", "start", "final"):
        sec, ex = tiny["at"][k]["secant"], plain["at"][k]
        assert sec["fd_step"] == 1e-7 and mm4["at"][k]["secant"]["fd_step"] == 0.004
        assert sec["in_cost"] == ex["in_cost"] and sec["sigmas"] == ex["sigmas"]
        for t in ("reprojection", "photometric", "joint"):
            for f in ("gradient", "hessian", "fisher", "shift", "sigma_r_deg", "sigma_t_m"):
                _close(sec["terms"][t][f], ex["terms"][t][f], 1e-4)
        assert len(sec["patches"]) == len(ex["patches"])
        for p, q in zip(sec["patches"], ex["patches"]):
            _close(p["hessian"], q["hessian"], 1e-4)
            _close(p["centre_px"], q["centre_px"], 1e-12)
        # the keypoints are smooth: their secant over 4 mm is their derivative to O(h^2)
        rep = mm4["at"][k]["secant"]["terms"]["reprojection"]
        _close(rep["hessian"], ex["terms"]["reprojection"]["hessian"], 1e-3)
        r = mm4["at"][k]["secant"]["ratio"]
        assert set(r) == {"trace_r", "trace_t", "sigma_r", "sigma_t"}


def test_every_secant_shift_is_minus_the_pseudo_inverse_step(docs):
    from nerfels.solve.information import pseudo_inverse

    _, _, mm4, _ = docs
    for k in ("gt", "final"):
        sec = mm4["at"][k]["secant"]
        for t in (*sec["terms"].values(), *sec["patches"]):
            H_plus = pseudo_inverse(np.asarray(t["hessian"]))[0]
            np.testing.assert_allclose(t["shift"], -H_plus @ np.asarray(t["gradient"]), rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(np.sum([p["hessian"] for p in sec["patches"]], 0),
                                   sec["terms"]["photometric"]["hessian"], rtol=1e-9)
        assert np.isfinite(np.asarray(sec["patches"][0]["pull_px"], float)).all()


def test_the_png_and_the_words(docs, seq, tmp_path, capsys):  # noqa: F811
    from nerfels.cli.diagnose import secant_caption

    plain, _, mm4, base = docs
    assert (base / "mm4" / "diagnosis.png").stat().st_size > 10_000
    words = secant_caption(mm4)
    assert "secant over 4 mm / mrad" in words and "photometric" in words and "reprojection" in words
    sh = mm4["at"]["gt"]["secant"]["terms"]["photometric"]["shift_r_deg"]
    assert f"-> {sh:.3g} deg" in words
    for bad in ("0", "-0.001", "0.5", "nan"):
        assert main(["diagnose", str(seq), *ARGS, "--fd-step", bad, "--out", str(tmp_path / "x")]) == 1
        err = capsys.readouterr().err
        assert "--fd-step must be in (0, 0.1]" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()

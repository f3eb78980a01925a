"""The Student-t scale is written once (``solve.lm.student_fixed_point``): ``direct``'s
``residual_scale`` and the joint term's ``student_sigma`` both run it, and both give the bits
they gave before it was shared (main d37068a, where each had its own loop).

The pinned values are those two functions' outputs on main d37068a for the vectors below
(``float.hex``): an odd count, an even count with outliers, non-finite entries, values under
the floor; ``student_sigma`` on float64 and float32 columns and on 3-vectors.  The estimates
themselves are checked against known scales in tests/solve/test_photo_student.py and
tests/methods/test_direct_properties.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfels.methods.direct import DirectConfig, residual_scale
from nerfels.solve.lm import student_fixed_point, student_sigma


def _vectors() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(20)
    a = 0.03 * rng.standard_t(5, size=1001)  # odd count
    b = 0.05 * rng.normal(size=1000)
    b[::50] = 3.0  # even count, outliers
    c = a.copy()[:400]
    c[7], c[9] = np.nan, np.inf  # non-finite entries
    d = np.full(5, 1e-9)  # under the floor
    return {"a": a, "b": b, "c": c, "d": d}


# (vector, robust) -> residual_scale on d37068a
DIRECT = {
    ("a", "student-t"): "0x1.db7a6c2add0b1p-6", ("a", "huber"): "0x1.e72b52cfa1710p-6",
    ("a", "none"): "0x1.424a7738d9685p-5",
    ("b", "student-t"): "0x1.7de243e324e0ep-5", ("b", "huber"): "0x1.a4c368611458dp-5",
    ("b", "none"): "0x1.b571b591e4306p-2",
    ("c", "student-t"): "0x1.e9e782ec86afcp-6", ("c", "huber"): "0x1.e4833c956a28bp-6",
    ("c", "none"): "0x1.60573e3506c45p-5",
    ("d", "student-t"): "0x1.0624dd2f1a9fcp-10", ("d", "huber"): "0x1.0624dd2f1a9fcp-10",
    ("d", "none"): "0x1.0624dd2f1a9fcp-10",
}
# (vector, dtype) -> student_sigma(column, 5, 1e-3) on d37068a
JOINT = {
    ("a", torch.float64): "0x1.db7a6c2add0b1p-6", ("a", torch.float32): "0x1.db7a6c2d1db1fp-6",
    ("b", torch.float64): "0x1.7de243187a256p-5", ("b", torch.float32): "0x1.7de2431353c56p-5",
    ("c", torch.float64): "0x1.e9e739b52c3c5p-6", ("c", torch.float32): "0x1.e9e739b44dc80p-6",
    ("d", torch.float64): "0x1.0624dd2f1a9fcp-10", ("d", torch.float32): "0x1.0624dd2f1a9fcp-10",
}
# dtype -> (student_sigma(z, 5, 1e-4), student_sigma(z, 3, 1e-4, iterations=4)) on d37068a
JOINT3 = {torch.float64: ("0x1.4329c97cff3fep-6", "0x1.33f10851b7b4ap-6"),
          torch.float32: ("0x1.4329c97deda2cp-6", "0x1.33f1084d609dap-6")}


@pytest.mark.parametrize("key", sorted(DIRECT))
def test_directs_scale_has_its_old_bits(key):
    name, robust = key
    got = residual_scale(_vectors()[name], DirectConfig(robust=robust, student_nu=5.0, sigma_min=1e-3))
    assert got.hex() == DIRECT[key]


@pytest.mark.parametrize("key", sorted(JOINT, key=str))
def test_the_joint_terms_scale_has_its_old_bits(key):
    name, dtype = key
    r = torch.from_numpy(_vectors()[name][:, None]).to(dtype)
    assert student_sigma(r, 5.0, 1e-3).hex() == JOINT[key]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_joint_terms_vector_scale_has_its_old_bits(dtype):
    rng = np.random.default_rng(21)
    z = rng.normal(size=(3000, 3)) * 0.02 / np.sqrt(rng.chisquare(5, size=(3000, 1)) / 5)
    z[5, 1] = np.nan
    z = torch.from_numpy(z).to(dtype)
    assert (student_sigma(z, 5.0, 1e-4).hex(), student_sigma(z, 3.0, 1e-4, iterations=4).hex()) == JOINT3[dtype]


def test_both_run_the_one_fixed_point():
    # each caller is the shared iteration from its own start (direct: numpy's median of |r|,
    # the joint term: torch's, the lower middle value of an even count)
    r = _vectors()["b"]
    start = max(1.4826 * float(np.median(np.abs(r))), 1e-3) ** 2
    cfg = DirectConfig(robust="student-t", student_nu=4.0, sigma_min=1e-3)
    assert residual_scale(r, cfg) == student_fixed_point(r * r, 1, 4.0, start, 1e-3)
    t = torch.from_numpy(r[:, None])
    start_t = max(1.4826 * float(t.abs().median()), 1e-3) ** 2
    assert start_t != start  # the starts differ, so the two results differ in their last bits
    assert student_sigma(t, 4.0, 1e-3) == student_fixed_point((t**2).sum(-1), 1, 4.0, start_t, 1e-3)
    # the fixed point it reaches: sigma^2 = mean(w r^2), w = (nu + 1) / (nu + r^2 / sigma^2), to 1e-4
    s2 = residual_scale(r, cfg) ** 2
    assert np.mean(r * r * 5.0 / (4.0 + r * r / s2)) == pytest.approx(s2, rel=2e-4)

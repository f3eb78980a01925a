"""scripts/translation_scale.py (docs/results.md §3.69's caveat): a planted depth scale comes
back as the translation's length ratio and projection, the direction angle is exact, and the
sign test is the binomial one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.helpers import load_script


@pytest.fixture(scope="module")
def ts():
    return load_script("translation_scale")


def _pose(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def test_a_planted_scale_is_the_ratio_and_the_projection(ts):
    rng = np.random.default_rng(0)
    for _ in range(5):
        t = rng.normal(size=3)
        r, p, a = ts.scale_figures(_pose(np.eye(3), 1.03 * t), _pose(np.eye(3), t))
        assert r == pytest.approx(1.03, abs=1e-12) and p == pytest.approx(1.03, abs=1e-12) and a == pytest.approx(0, abs=1e-5)


def test_the_direction_angle_and_projection_of_a_turned_translation(ts):
    r, p, a = ts.scale_figures(_pose(np.eye(3), [math.cos(0.1), math.sin(0.1), 0]), _pose(np.eye(3), [2.0, 0, 0]))
    assert r == pytest.approx(0.5) and p == pytest.approx(math.cos(0.1) / 2) and a == pytest.approx(math.degrees(0.1))
    with pytest.raises(ValueError, match="zero"):
        ts.scale_figures(np.eye(4), np.eye(4))


def test_sign_test_and_summary(ts):
    assert ts.sign_test(5, 10) == pytest.approx(1.0)
    assert ts.sign_test(0, 10) == pytest.approx(2 / 1024)
    assert ts.sign_test(8, 10) == pytest.approx(2 * (1 + 10 + 45) / 1024)
    s = ts.summarise([0.9, 1.0, 1.2], [0.95, 1.05, 1.1], [1.0, 2.0, 3.0])
    assert (s["n"], s["projection_above_1"], s["median_ratio"], s["median_angle_deg"]) == (3, 2, 1.0, 2.0)
    assert s["sign_p"] == pytest.approx(1.0)


def test_run_figures_read_each_solved_pair_against_its_truth(ts):
    """A run whose solved poses are the truth with the translation 1.05 times as long reads a
    ratio and a projection of 1.05 and a direction angle of 0, whatever the frames' poses; a
    failed pair (its pose a fallback 3 times as long) is not counted (session 18)."""
    from scipy.spatial.transform import Rotation

    class Frame:
        def __init__(self, seed):
            self.T_world_cam = _pose(Rotation.random(random_state=seed).as_matrix(),
                                     np.random.default_rng(seed).normal(size=3))

    seq = {f"f{k}": Frame(k) for k in range(4)}

    def rec(ref, query, scale, status="ok"):
        T = np.linalg.inv(seq[query].T_world_cam) @ seq[ref].T_world_cam  # T_query_ref
        T[:3, 3] *= scale
        return {"ref": ref, "query": query, "status": status, "T_query_ref": T.tolist()}

    results = {"pairs": [rec("f0", "f1", 1.05), rec("f1", "f2", 1.05), rec("f0", "f3", 3.0, "failed"),
                         rec("f2", "f3", 1.05)]}
    s = ts.run_figures(seq, results)
    assert s["n"] == 3
    assert s["median_ratio"] == pytest.approx(1.05, abs=1e-12)
    assert s["median_projection"] == pytest.approx(1.05, abs=1e-12)
    assert s["median_angle_deg"] == pytest.approx(0.0, abs=1e-5)
    assert s["projection_above_1"] == 3

"""Float settings are checked by one rule (nerfels._config.float_problem): never NaN,
infinite only where the default is (issue #13, item 5), for ``--option`` values
(``coerce_option``) and for config fields (``check_fields`` / ``check_floats``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from nerfels._config import check_fields, float_problem
from nerfels.errors import ConfigError
from nerfels.methods import MethodContext, get_method
from nerfels.methods.pnp import coerce_option
from nerfels.pose.lift import LiftConfig
from nerfels.pose.pnp import PnPConfig
from nerfels.solve.joint import JointConfig


def test_float_problem_rule():
    assert float_problem(4.0, 4.0) is None and float_problem(-1e300, 0.5) is None
    assert float_problem(math.nan, 4.0) == "a number, not NaN"
    assert float_problem(math.nan, math.inf) == "a number, not NaN"
    assert float_problem(math.inf, 4.0) == float_problem(-math.inf, 4.0) == "finite"
    assert float_problem(math.inf, math.inf) is None  # "no limit" where the default says so


@pytest.mark.parametrize("text", ["inf", "-inf", "Infinity", "1e999", "nan", "NaN", " -nan "])
def test_coerce_option_refuses_non_finite_floats(text):
    with pytest.raises(ConfigError, match=rf"pnp option 'ransac_px': must be (finite|a number, not NaN), got '{text}'"):
        coerce_option("ransac_px", text, 4.0)


def test_coerce_option_keeps_finite_and_meaningful_infinity():
    assert coerce_option("ransac_px", "8", 4.0) == 8.0
    assert coerce_option("lift_max_depth", "inf", math.inf) == math.inf
    with pytest.raises(ConfigError, match="not NaN"):
        coerce_option("lift_max_depth", "nan", math.inf)
    with pytest.raises(ConfigError, match="expected an integer, got 'inf'"):
        coerce_option("max_iterations", "inf", 10_000)
    with pytest.raises(ConfigError, match="expected an integer, got 'nan'"):
        coerce_option("max_iterations", "nan", 10_000)


def test_methods_refuse_non_finite_options():
    with pytest.raises(ConfigError, match="pnp option 'ransac_px': must be finite"):
        get_method("pnp", MethodContext(features="gt", options={"ransac_px": "inf"}))
    with pytest.raises(ConfigError, match="colour option 'lr': must be a number, not NaN"):
        get_method("colour", MethodContext(features="gt", options={"lr": "nan"}))
    with pytest.raises(ConfigError, match="colour option 'init_perturb_m': must be finite"):
        get_method("colour", MethodContext(features="gt", options={"init_perturb_m": "inf"}))
    m = get_method("pnp", MethodContext(features="gt", options={"lift_max_depth": "inf"}))
    assert m.lift_config.max_depth == math.inf


def test_configs_refuse_non_finite_fields():
    with pytest.raises(ConfigError, match=r"PnPConfig.ransac_px must be finite, got inf"):
        PnPConfig(ransac_px=math.inf)
    with pytest.raises(ConfigError, match=r"PnPConfig.confidence must be a number, not NaN, got nan"):
        PnPConfig(confidence=math.nan)
    with pytest.raises(ConfigError, match=r"JointConfig.lr must be finite, got inf"):
        JointConfig(lr=math.inf)
    assert LiftConfig(max_depth=math.inf).max_depth == math.inf


@dataclass(frozen=True)
class _Toy:
    a: float = 1.0
    b: float = math.inf

    def __post_init__(self) -> None:
        check_fields(self, [("a", not self.a < 0, ">= 0")])  # NaN would pass this row alone


def test_check_fields_runs_the_float_rule_first():
    assert _Toy(a=2.0, b=math.inf).b == math.inf
    with pytest.raises(ConfigError, match=r"_Toy.a must be a number, not NaN, got nan"):
        _Toy(a=math.nan)
    with pytest.raises(ConfigError, match=r"_Toy.b must be a number, not NaN"):
        _Toy(b=math.nan)
    with pytest.raises(ConfigError, match=r"_Toy.a must be >= 0, got -1.0"):
        _Toy(a=-1.0)

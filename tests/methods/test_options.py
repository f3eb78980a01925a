"""``nerfels.methods.options``: every method option is a config dataclass's field, set by
its name from a string as a command line types it, and a wrong value is one
``ConfigError`` line naming the method and the option."""

from __future__ import annotations

import dataclasses
import math
import typing

import pytest

from nerfels.errors import ConfigError
from nerfels.methods import MethodContext, get_method
from nerfels.methods.options import config_options, parse_option


def _typed(value) -> str:
    """``value`` as a command line types it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return ",".join(_typed(v) for v in value)
    return repr(value) if isinstance(value, float) else str(value)


def _tables():
    """(method, {option: ConfigOption}, method -> the config the option lands in)."""
    from nerfels.methods.direct import DirectConfig
    from nerfels.pose.confidence import ConfidenceConfig
    from nerfels.pose.lift import LiftConfig
    from nerfels.pose.pnp import PnPConfig
    from nerfels.solve.joint import JointConfig
    from nerfels.solve.selection import SelectionConfig
    from nerfels.solve.splat import SplatConfig

    return [
        ("planar", config_options(JointConfig, exclude=("emit_every",)), lambda m: m.joint),
        ("planar", config_options(SelectionConfig), lambda m: m.selection),
        ("planar", config_options(PnPConfig, exclude=("seed",)), lambda m: m.pnp.pnp_config),
        ("planar", config_options(LiftConfig, "lift_"), lambda m: m.pnp.lift_config),
        ("planar", config_options(ConfidenceConfig, "accept_"), lambda m: m.pnp.pnp_config.accept),
        ("simulated", config_options(SplatConfig), lambda m: m.patches.config),
        ("direct", config_options(DirectConfig), lambda m: m.config),
    ]


def _cases():
    out, seen = [], set()
    for method, table, where in _tables():
        for name, opt in table.items():
            if (method, name) not in seen:  # a refining method's own field shadows the PnP one (``solver``)
                out.append((method, name, opt, where))
                seen.add((method, name))
    return out


CASES = _cases()


def _other_values(opt):
    """Values other than the default, in the order tried: one of them the config accepts."""
    d, kind = opt.default, opt.kind
    if kind is bool:
        return [not d]
    if kind is int:
        return [d + 1, d * 2, max(d - 1, 0)]
    if kind is float:
        base = d if math.isfinite(d) and d != 0 else 1.0
        return [base * 0.5, base * 0.9, base * 1.1, base * 2, 0.5, 0.01]
    if typing.get_origin(kind) is tuple:
        n = len(d) if d else 2
        item = typing.get_args(kind)[0]
        return [tuple(item(v) + 1 for v in d) if d else tuple(item(k + 1) for k in range(n)), (item(2),) * n,
                tuple(item(0.01 * (k + 1)) if item is float else item(k + 1) for k in range(n))]
    return []  # strings: the choices are each config's own (checked by its __post_init__)


@pytest.mark.parametrize("method,name,opt,where", CASES, ids=[f"{c[0]}:{c[1]}" for c in CASES])
def test_every_config_field_is_settable_by_name_from_a_typed_string(method, name, opt, where):
    ctx = dict(features="gt")
    # the default, typed: the same field value, of the field's type
    got = getattr(where(get_method(method, MethodContext(**ctx, options={name: _typed(opt.default)}))), opt.field)
    assert got == opt.default and type(got) is type(opt.default)
    # another value, typed: that value in the config
    tried = []
    for value in _other_values(opt):
        try:
            m = get_method(method, MethodContext(**ctx, options={name: _typed(value)}))
        except ConfigError as exc:  # outside the field's range: the error names the option
            assert name in str(exc) or opt.field in str(exc), str(exc)
            tried.append(value)
            continue
        assert getattr(where(m), opt.field) == pytest.approx(value), (name, value)
        break
    else:
        if _other_values(opt):
            pytest.fail(f"{method} option {name}: none of {tried} accepted")


@pytest.mark.parametrize("method,name,opt,where", CASES, ids=[f"{c[0]}:{c[1]}" for c in CASES])
def test_a_wrong_value_is_one_line_naming_the_option(method, name, opt, where):
    with pytest.raises(ConfigError) as exc:
        get_method(method, MethodContext(features="gt", options={name: "?x"}))
    text = str(exc.value)
    assert "\n" not in text and (f" option '{name}': " in text or f"Config.{opt.field} " in text), text


def test_patch_and_perturbation_options_and_the_unknown_one():
    m = get_method("planar", MethodContext(features="gt", options={"patch_size": "8", "init_perturb_m": "0.01"}))
    assert m.patch_options == {"patch_size": 8, "plane": "fronto"} and m.pnp.translation_m == 0.01
    with pytest.raises(ConfigError, match="planar option 'patch_size': expected an integer, got '8.5'"):
        get_method("planar", MethodContext(features="gt", options={"patch_size": "8.5"}))
    with pytest.raises(ConfigError, match="bogus") as exc:
        get_method("planar", MethodContext(features="gt", options={"bogus": "1"}))
    assert "lambda_photo" in str(exc.value) and "lift_min_depth" in str(exc.value)  # the valid names listed


def test_tuple_fields_take_the_separators_a_command_line_uses():
    from nerfels.methods.direct import DirectConfig
    from nerfels.solve.joint import JointConfig
    from nerfels.solve.selection import SelectionConfig

    sel, joint = config_options(SelectionConfig), config_options(JointConfig)
    assert parse_option(sel["grid"], "8x6", "m") == (8, 6) == parse_option(sel["grid"], "8,6", "m")
    assert parse_option(sel["grid"], [4, 3], "m") == (4, 3)
    assert parse_option(sel["drop_matches"], "17 42", "m") == (17, 42) == parse_option(sel["drop_matches"], "17+42", "m")
    assert parse_option(sel["drop_matches"], "", "m") == ()
    assert parse_option(joint["blur_sigmas"], "4, 2,1,0", "m") == (4.0, 2.0, 1.0, 0.0)
    assert parse_option(config_options(DirectConfig)["grid"], "8x6", "direct") == (8, 6)
    for bad in ("8by6", "8", "8x6x2", "8x"):
        with pytest.raises(ConfigError, match=r"^m option 'grid': expected"):
            parse_option(sel["grid"], bad, "m")
    with pytest.raises(ConfigError, match="'drop_matches'"):
        parse_option(sel["drop_matches"], "1,x", "m")
    with pytest.raises(ConfigError, match="'blur_sigmas'"):
        parse_option(joint["blur_sigmas"], "4,nan", "m")


def test_the_tables_are_the_configs_fields():
    """No hand copy: a config's field list is its option list (here JointConfig's, less the
    observer cadence, which is no option)."""
    from nerfels.methods.refine import refine_option_names
    from nerfels.solve.joint import JointConfig

    names = set(refine_option_names({}))
    assert {f.name for f in dataclasses.fields(JointConfig)} - names == {"emit_every"}

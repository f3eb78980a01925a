"""``coerce_option`` on every spelling it documents and at its edges: an integer field
takes whole numbers in any float spelling and refuses a fraction (no silent
truncation), a bool field takes each of its eight words in any case and refuses
others, and every value is returned with the default's type."""

from __future__ import annotations

import pytest

from nerfels.errors import ConfigError
from nerfels.methods.options import coerce_option


@pytest.mark.parametrize("text, value", [("3", 3), ("3.0", 3), (" 7 ", 7), ("1e3", 1000), (5.0, 5), (-2, -2)])
def test_integer_fields_take_whole_numbers_in_any_spelling(text, value):
    out = coerce_option("iters", text, 10)
    assert out == value and type(out) is int


@pytest.mark.parametrize("text", ["3.7", 2.5, "1e-3", "three", ""])
def test_integer_fields_refuse_fractions_and_words_naming_the_option(text):
    with pytest.raises(ConfigError, match=r"pnp option 'iters': expected an integer, got"):
        coerce_option("iters", text, 10)


@pytest.mark.parametrize("text, value", [
    ("1", True), ("true", True), ("yes", True), ("on", True), ("TRUE", True), (" On ", True),
    ("0", False), ("false", False), ("no", False), ("off", False), ("OFF", False), (" No", False)])
def test_bool_fields_take_each_documented_word(text, value):
    assert coerce_option("accept_enabled", text, True) is value
    assert coerce_option("accept_enabled", text, False) is value  # whatever the default


@pytest.mark.parametrize("text", ["maybe", "2", "", "enabled"])
def test_bool_fields_refuse_other_words(text):
    with pytest.raises(ConfigError, match=r"option 'accept_enabled': expected true or false"):
        coerce_option("accept_enabled", text, True)


def test_float_and_string_fields_keep_their_type():
    out = coerce_option("ransac_px", "4", 4.0)
    assert out == 4.0 and type(out) is float
    assert coerce_option("features", 12, "sift") == "12"


@pytest.mark.parametrize("value", [True, False, "np.True_"])
@pytest.mark.parametrize("name, default, kind", [("iters", 10, "an integer"), ("ransac_px", 4.0, "a number")])
def test_a_boolean_is_not_a_number(value, name, default, kind):
    """``options={"iters": True}`` from Python: Python counts True as 1, so it was taken as
    one iteration (session 17); a boolean, numpy's too, is refused for a number."""
    import numpy as np

    value = np.True_ if value == "np.True_" else value
    with pytest.raises(ConfigError, match=rf"^pnp option '{name}': expected {kind}, got (np\.)?(True|False)_?$"):
        coerce_option(name, value, default)


@pytest.mark.parametrize("value", [2.5, 2, -1, [1]])
def test_a_bool_field_takes_a_number_only_as_0_or_1(value):
    """``bool(2.5)`` is True: a bool field took any number (session 17); 0 and 1 (and
    booleans) are its only numbers."""
    with pytest.raises(ConfigError, match=r"^pnp option 'accept_enabled': expected true or false, got "):
        coerce_option("accept_enabled", value, True)
    assert coerce_option("accept_enabled", 0, True) is False and coerce_option("accept_enabled", 1.0, False) is True
    import numpy as np

    assert coerce_option("accept_enabled", np.False_, True) is False

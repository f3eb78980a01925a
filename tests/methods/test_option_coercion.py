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

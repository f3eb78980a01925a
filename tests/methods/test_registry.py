"""The method registry's public face: names, factories, built-in or registered."""

import pytest

from nerfels import methods
from nerfels.errors import ConfigError
from nerfels.methods import MethodContext, available_methods, get_factory, get_method, is_builtin, register


def test_builtin_factory_is_imported_on_demand_and_builds_the_method():
    from nerfels.methods.pnp import PnPMethod, make_pnp

    assert get_factory("pnp") is make_pnp
    assert is_builtin("pnp") and "pnp" in available_methods()
    assert isinstance(get_method("pnp", MethodContext(features="sift")), PnPMethod)


def test_registered_method_is_listed_but_not_builtin():
    @register("test-registry-constant")
    def make(context):  # noqa: ARG001
        return "built"

    try:
        assert get_factory("test-registry-constant") is make
        assert get_method("test-registry-constant", MethodContext()) == "built"
        assert not is_builtin("test-registry-constant")
        assert "test-registry-constant" in available_methods()
    finally:
        methods._FACTORIES.pop("test-registry-constant")  # noqa: SLF001 - leave the registry as found


def test_unknown_method_lists_the_available_ones():
    # Other test modules register their own methods (the harness's 'dies-once', ...), so
    # the list is every available name, sorted, with all the built-ins in it.
    with pytest.raises(ConfigError) as err:
        get_factory("nope")
    prefix = "unknown method 'nope'; available: "
    assert str(err.value).startswith(prefix)
    listed = str(err.value)[len(prefix):].split(", ")
    assert listed == available_methods() == sorted(listed)
    assert {"colour", "dense", "inerf", "nerfels", "nerfels-known", "planar", "pnp", "simulated"} <= set(listed)
    assert not is_builtin("nope")

"""Every size option has an upper bound checked before anything is allocated (issue 24's
probe: 100000 inversion hypotheses exhausted 22 GB; huge crops, bake grids and sample
counts gave MemoryError tracebacks; a basin grid of 100000 ran without end)."""

from __future__ import annotations

import pytest

from nerfels.errors import ConfigError
from nerfels.eval.basin import BasinConfig
from nerfels.methods.pnp import SIZE_BOUNDS, coerce_option


@pytest.mark.parametrize("name", sorted(SIZE_BOUNDS))
def test_each_bound_admits_its_value_and_refuses_one_more(name):
    bound = SIZE_BOUNDS[name][0]
    assert coerce_option(name, str(bound), 0, "m") == bound
    with pytest.raises(ConfigError, match=rf"m option '{name}': must be at most {bound} \(") as info:
        coerce_option(name, str(bound + 1), 0, "m")
    assert "\n" not in str(info.value)
    assert coerce_option(name, "-1", 0, "m") == -1  # "the default" sentinels stay allowed


def test_each_refusal_says_what_more_would_cost_time_or_memory():
    """Session 15's leftover: ``n_select=129`` was refused because "larger sizes exhaust memory",
    but a patch count costs time (100000 coverage patches ran past 3 minutes at ``iters=2``), as
    a blur's kernel does; the sizes that allocate still say memory."""
    from nerfels.methods.options import SIZE_COSTS

    assert set(SIZE_COSTS) == {"n_select", "query_blur_px", "blur_sigmas", "regrid"} and set(SIZE_COSTS) <= set(SIZE_BOUNDS)
    with pytest.raises(ConfigError) as info:
        coerce_option("n_select", "129", 0, "planar")
    assert str(info.value) == ("planar option 'n_select': must be at most 128 (patches per reference image [6; up "
                               "to 48 in the studies]; more patches take minutes a solve: each is rendered and "
                               "differenced every step), got '129'")
    for name in ("query_blur_px", "blur_sigmas"):
        with pytest.raises(ConfigError, match=r"larger blurs take minutes") as info:
            coerce_option(name, "65", 0, "m")
        assert "memory" not in str(info.value)
    with pytest.raises(ConfigError, match=r"each round is a whole solve\), got '21'") as info:  # regrid's rounds
        coerce_option("regrid", "21", 0, "m")
    assert "memory" not in str(info.value)
    for name in sorted(set(SIZE_BOUNDS) - set(SIZE_COSTS)):
        with pytest.raises(ConfigError, match=r"; larger sizes exhaust memory\), got"):
            coerce_option(name, str(SIZE_BOUNDS[name][0] + 1), 0, "m")


def test_unbounded_names_and_floats_are_untouched():
    assert coerce_option("seed", "123456789", 0) == 123456789
    assert coerce_option("lambda_photo", "1e9", 1.0) == 1e9


@pytest.mark.parametrize("method, option", [("planar", "iters=100000000"), ("planar", "patch_size=100000"),
                                            ("planar", "n_select=100000"), ("simulated", "n_select=129"),
                                            ("nerfels", "inversion_hypotheses=100000"),
                                            ("nerfels", "bake_resolution=4000"), ("nerfels", "render_coarse=100000"),
                                            ("nerfels", "inversion_crop_size=100000")])
def test_a_method_with_a_huge_size_is_refused_when_built(method, option):
    from pathlib import Path

    from nerfels.methods import get_method
    from nerfels.methods.base import MethodContext

    key, value = option.split("=")
    model = Path(__file__).resolve().parents[2] / "assets" / "demo" / "model.pt"
    ctx = MethodContext(options={key: value}, model_path=model if method == "nerfels" else None)
    with pytest.raises(ConfigError, match=f"option '{key}': must be at most"):
        get_method(method, ctx)


def test_basin_grid_and_per_cell_are_bounded():
    assert BasinConfig(grid=25, per_cell=20).grid == 25
    for kw in ({"grid": 26}, {"grid": 100000}, {"per_cell": 21}):
        with pytest.raises(ConfigError):
            BasinConfig(**kw)


@pytest.mark.parametrize("option", ["query_blur_px=1000000", "blur_sigmas=4,1000000"])
def test_a_huge_blur_is_refused_before_the_kernel_is_built(option):
    """Issue 24's probe, tried again: query_blur_px=1e6 hung for over ten minutes building
    a Gaussian kernel of millions of taps."""
    from nerfels.methods import MethodContext, get_method

    name = option.split("=")[0]
    with pytest.raises(ConfigError, match=rf"option '{name}': must be at most 64 \("):
        get_method("planar", MethodContext(features="gt", options=dict([option.split("=")])))

"""Config helpers: the first failing check names class, field, expectation and value;
dict round trips rebuild nested configs and tuples and refuse unknown keys."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import pytest

from nerfels._config import BOUNDS, Config, check_fields, config_from_dict, config_to_dict, setting
from nerfels.errors import ConfigError


@dataclass(frozen=True)
class _Inner:
    skips: tuple[int, ...] = (2,)
    width: int = 4


@dataclass(frozen=True)
class _Outer:
    inner: _Inner = field(default_factory=_Inner)
    lr: float = 0.1
    name: str | None = None

    def __post_init__(self) -> None:
        check_fields(self, [("lr", self.lr > 0, "> 0"),
                            ("name", self.name is None or bool(self.name), "None or a non-empty string")])


def test_check_fields_raises_on_the_first_failing_row():
    _Outer(lr=0.5)
    with pytest.raises(ConfigError, match=r"^_Outer\.lr must be > 0, got -1\.0$"):
        _Outer(lr=-1.0, name="")
    with pytest.raises(ConfigError, match=r"^_Outer\.name must be None or a non-empty string, got ''$"):
        _Outer(name="")


def test_dict_round_trip_rebuilds_nested_configs_and_tuples():
    cfg = _Outer(inner=_Inner(skips=(0, 3), width=7), lr=0.25, name="x")
    d = config_to_dict(cfg)
    assert d == {"inner": {"skips": [0, 3], "width": 7}, "lr": 0.25, "name": "x"}
    back = config_from_dict(_Outer, d)
    assert back == cfg and isinstance(back.inner, _Inner) and back.inner.skips == (0, 3)
    # missing fields take the class defaults, nested ones too
    assert config_from_dict(_Outer, {"inner": {"width": 9}}) == _Outer(inner=_Inner(width=9))


def test_from_dict_refuses_unknown_keys_at_any_depth():
    with pytest.raises(ConfigError, match=r"_Outer has no field bogus; its fields are inner, lr, name"):
        config_from_dict(_Outer, {"bogus": 1})
    with pytest.raises(ConfigError, match=r"_Inner has no field depth; its fields are skips, width"):
        config_from_dict(_Outer, {"inner": {"depth": 3}})
    with pytest.raises(ConfigError, match="mapping"):
        config_from_dict(_Outer, [1, 2])


def test_from_dict_names_missing_fields_without_defaults_and_to_dict_copies_mappings():
    @dataclass(frozen=True)
    class _Needs:
        near: float
        far: float
        options: dict = field(default_factory=dict)

    with pytest.raises(ConfigError, match=r"^_Needs is missing field near, far$"):
        config_from_dict(_Needs, {})
    cfg = _Needs(near=0.5, far=2.0, options={"k": (1, 2)})
    d = config_to_dict(cfg)
    assert d == {"near": 0.5, "far": 2.0, "options": {"k": [1, 2]}}
    d["options"]["k"] = 3  # a new dict, not the frozen config's own
    assert cfg.options == {"k": (1, 2)}


def test_configs_without_presets_store_the_same_dicts():
    """DenseConfig and SceneBounds on the base: the dicts they wrote by hand before."""
    import numpy as np

    from nerfels.methods.dense import DenseConfig
    from nerfels.render.scene_nerf import SceneBounds

    dense = DenseConfig(depth_max=3.5, iterations=(4, 2))
    old = {"depth_max": 3.5, "depth_min": 0.0, "depth_diff_max": 0.03, "iterations": [4, 2]}
    assert dense.to_dict() == {**old, "term": "hybrid"}  # `term` came later (issue 20)
    assert DenseConfig.from_dict(old) == dense  # a dict written before it still reads back
    assert DenseConfig.from_dict(dense.to_dict()) == dense and DenseConfig.from_dict({}).iterations == (20, 10, 5)
    T = np.eye(4)
    T[:3, 3] = (0.5, -1.0, 2.0)
    b = SceneBounds(T_scene_world=tuple(map(tuple, T)), half_extent=(1, 2, 3), near=0, far=5)
    assert b.to_dict() == {"T_scene_world": T.tolist(), "half_extent": [1.0, 2.0, 3.0], "near": 0.0, "far": 5.0}
    assert type(b.near) is float and SceneBounds.from_dict(b.to_dict()) == b
    with pytest.raises(ConfigError, match="SceneBounds is missing field far"):
        SceneBounds.from_dict({k: v for k, v in b.to_dict().items() if k != "far"})
    with pytest.raises(ConfigError, match="SceneBounds fields must be numbers"):
        SceneBounds.from_dict({**b.to_dict(), "half_extent": None})


def test_real_configs_round_trip():
    from nerfels.render.scene_nerf import SceneNerfConfig
    from nerfels.train.autodecoder import TrainConfig
    from nerfels.train.scene import SceneTrainConfig

    for preset in ("cpu", "paper"):
        for cls in (TrainConfig, SceneTrainConfig, SceneNerfConfig):
            cfg = cls.preset(preset)
            d = cfg.to_dict()
            assert cls.from_dict(d) == cfg
            assert d["decoder" if cls is not SceneTrainConfig else "model"] is not None
    assert TrainConfig.preset("cpu").to_dict()["decoder"]["skips"] == [2]


def _config_classes():
    from nerfels.mining.mine import MiningConfig
    from nerfels.render.baked import BakeConfig
    from nerfels.render.decoder import DecoderConfig
    from nerfels.render.scene_nerf import SceneNerfConfig
    from nerfels.render.volume import RenderConfig
    from nerfels.solve.inversion import InversionConfig
    from nerfels.train.autodecoder import TrainConfig
    from nerfels.train.scene import SceneTrainConfig

    return [BakeConfig, DecoderConfig, SceneNerfConfig, RenderConfig, InversionConfig, TrainConfig, SceneTrainConfig,
            MiningConfig]


def test_config_base_presets_replace_and_round_trip():
    """Every config on the shared base: each preset is the defaults with its PRESETS
    fields, overrides win, ``replace`` re-checks, and ``from_dict(to_dict())`` is exact."""
    import dataclasses

    from nerfels._config import Config

    for cls in _config_classes():
        assert issubclass(cls, Config) and cls.PRESETS, cls
        for name, fields in cls.PRESETS.items():
            c = cls.preset(name)
            assert c == cls(**fields) and cls.from_dict(c.to_dict()) == c, (cls, name)
            assert c.to_dict() == config_to_dict(c)
        first = next(iter(cls.PRESETS))
        numeric = next((f.name for f in dataclasses.fields(cls) if type(getattr(cls(), f.name)) in (int, float)))
        default = getattr(cls(), numeric)
        value = default // 2 if type(default) is int else default / 2  # valid for each class's first number
        assert getattr(cls.preset(first, **{numeric: value}), numeric) == value
        assert cls().replace(**{numeric: value}) == dataclasses.replace(cls(), **{numeric: value})
        with pytest.raises(ConfigError, match=rf"unknown {cls.PRESET_KIND} preset 'nope'; expected one of "
                                              rf"{', '.join(cls.PRESETS)}$"):
            cls.preset("nope")


def test_presets_hold_the_documented_values():
    from nerfels.render.decoder import DecoderConfig
    from nerfels.render.scene_nerf import SCENE_CODE_DIM, SceneNerfConfig
    from nerfels.render.volume import RenderConfig
    from nerfels.train.autodecoder import PRESETS, TrainConfig

    paper = DecoderConfig.preset("paper")
    assert (paper.width, paper.depth, paper.skips, paper.view_width, paper.separate_fine) == (256, 8, (4,), 128, True)
    assert SceneNerfConfig.preset("paper").decoder.code_dim == SCENE_CODE_DIM
    assert SceneNerfConfig.preset("paper").render.n_fine == 128
    assert PRESETS == ("cpu", "paper", "cpu-mlp", "textured")
    assert [TrainConfig.preset(p).batch_rays for p in PRESETS] == [512, 1024, 512, 512]
    assert TrainConfig.preset("cpu-mlp") == TrainConfig.preset("cpu")  # today's decoder under the tables' name
    textured = TrainConfig.preset("textured")
    assert textured.decoder == DecoderConfig.preset("cpu", texture_res=16) and textured.render == RenderConfig.preset("cpu")
    assert TrainConfig.preset("paper", lr=1e-3).decoder == paper


@dataclass(frozen=True)
class _Bounded(Config):
    grid: int = setting(5, integer=True, ge=1, le=25)
    max_t_m: float = setting(0.2, ge=0, unit="metres")
    cone_deg: float = setting(10.0, gt=0, le=180, unit="degrees")
    fraction: float = setting(0.3, ge=0, lt=1)
    crops: int | None = setting(24, integer=True, ge=2, none=True)
    split: str = setting("cone", choices=("cone", "widest"))
    tau: float = setting(0.02, gt=0, noun="a finite number", unit="(metres)")
    points: int = setting(2048, integer=True, ge=1, le=1 << 20, text="an integer in [1, 2^20]")
    free: float = 1.0


@pytest.mark.parametrize("changes, message", [
    ({"grid": 0}, "_Bounded.grid must be an integer in [1, 25], got 0"),
    ({"grid": 26}, "_Bounded.grid must be an integer in [1, 25], got 26"),
    ({"grid": 2.0}, "_Bounded.grid must be an integer in [1, 25], got 2.0"),
    ({"grid": True}, "_Bounded.grid must be an integer in [1, 25], got True"),
    ({"max_t_m": -0.1}, "_Bounded.max_t_m must be >= 0 metres, got -0.1"),
    ({"max_t_m": "a"}, "_Bounded.max_t_m must be >= 0 metres, got 'a'"),
    ({"cone_deg": 0.0}, "_Bounded.cone_deg must be in (0, 180] degrees, got 0.0"),
    ({"cone_deg": 180.5}, "_Bounded.cone_deg must be in (0, 180] degrees, got 180.5"),
    ({"fraction": 1.0}, "_Bounded.fraction must be in [0, 1), got 1.0"),
    ({"crops": 1}, "_Bounded.crops must be None or an integer >= 2, got 1"),
    ({"split": "x"}, "_Bounded.split must be one of cone, widest, got 'x'"),
    ({"tau": 0.0}, "_Bounded.tau must be a finite number > 0 (metres), got 0.0"),
    ({"points": 0}, "_Bounded.points must be an integer in [1, 2^20], got 0"),
    ({"tau": float("nan")}, "_Bounded.tau must be a number, not NaN, got nan"),  # the float rule first
])
def test_setting_bounds_are_checked_with_words_derived_from_them(changes, message):
    with pytest.raises(ConfigError) as info:
        _Bounded(**changes)
    assert str(info.value) == message


def test_setting_bounds_admit_their_edges_numpy_integers_and_none():
    import numpy as np

    cfg = _Bounded(grid=np.int64(25), max_t_m=0, cone_deg=180.0, fraction=0.0, crops=None, split="widest",
                   points=1 << 20)
    assert cfg.grid == 25 and cfg.crops is None
    assert _Bounded().replace(grid=1).grid == 1
    with pytest.raises(ConfigError, match=r"_Bounded\.grid must be an integer in \[1, 25\], got 0"):
        _Bounded().replace(grid=0)
    # the bounds are field metadata: the field keeps its default, and the dict its values
    assert _Bounded().to_dict()["grid"] == 5 and _Bounded.from_dict({"grid": 7}).grid == 7
    assert [f.default for f in dataclasses.fields(_Bounded)][:3] == [5, 0.2, 10.0]
    assert dataclasses.fields(_Bounded)[0].metadata[BOUNDS].expected() == "an integer in [1, 25]"


def test_bounds_run_before_the_classes_own_rows():
    @dataclass(frozen=True)
    class _Both(Config):
        depth_min: float = setting(0.1, ge=0)
        depth_max: float = 10.0

        def __post_init__(self) -> None:
            check_fields(self, [("depth_max", self.depth_max > self.depth_min, "> depth_min")])

    with pytest.raises(ConfigError, match=r"^_Both\.depth_min must be >= 0, got -1$"):
        _Both(depth_min=-1, depth_max=-2)
    with pytest.raises(ConfigError, match=r"^_Both\.depth_max must be > depth_min, got 0.05$"):
        _Both(depth_max=0.05)


def test_numpy_floats_meet_the_float_rule_and_bools_no_bound():
    import numpy as np

    with pytest.raises(ConfigError, match=r"^_Bounded\.tau must be finite, got np\.float32\(inf\)$"):
        _Bounded(tau=np.float32("inf"))
    with pytest.raises(ConfigError, match=r"^_Bounded\.max_t_m must be >= 0 metres, got True$"):
        _Bounded(max_t_m=True)
    assert _Bounded(max_t_m=np.float32(0.5)).max_t_m == 0.5

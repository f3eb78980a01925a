"""``inversion_key`` holds every input of ``invert_nerfel``: each field of the
``ReferenceCrop``, the config, the model digest and ``up_cam``, changed alone, gives
another key (a key that misses one is a stale memo or cache hit that returns another
crop's Nerfel bit for bit); the same inputs give the same key."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from nerfels.solve.inversion import InversionConfig, crop_from_arrays, inversion_key


def _crop(S: int = 8):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (S, S, 3)).astype(np.uint8)
    depth = rng.uniform(1.9, 2.1, (S, S)).astype(np.float32)
    mask = np.ones((S, S), bool)
    return crop_from_arrays(rgb, depth, mask, np.array([20.0, 21.0, 3.5, 3.25]), np.array([0.1, -0.05, 2.0]), 0.1)


def _changed(value):
    """``value`` with one entry moved (a tensor, an array or a number)."""
    if isinstance(value, torch.Tensor):
        out = value.clone()
        flat = out.reshape(-1)
        flat[0] = (flat[0] == 0) if out.dtype == torch.bool else flat[0] + 1
        return out
    if isinstance(value, np.ndarray):
        out = value.copy()
        out.reshape(-1)[0] += 1
        return out
    if isinstance(value, tuple):
        return value + ("another",)
    return value * 1.5


def test_each_input_changed_alone_changes_the_key():
    crop, cfg = _crop(), InversionConfig()
    up = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    key = inversion_key("model-a", crop, cfg, up)
    assert key == inversion_key("model-a", _crop(), InversionConfig(), up.clone())  # equal inputs, equal keys
    fields = [f.name for f in dataclasses.fields(crop)]
    several = {"rays_o", "view", "views"}  # a stacked crop's (several views; None / () for one view)
    assert set(fields) == {"rgb", "depth", "mask", "classes", "rays_d", "center_cam", "K_crop", "radius"} | several
    for name in [f for f in fields if f not in several]:
        moved = dataclasses.replace(crop, **{name: _changed(getattr(crop, name))})
        assert inversion_key("model-a", moved, cfg, up) != key, name
    assert inversion_key("model-b", crop, cfg, up) != key
    assert inversion_key("model-a", crop, dataclasses.replace(cfg, seed=cfg.seed + 1), up) != key
    assert inversion_key("model-a", crop, cfg, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)) != key
    assert inversion_key("model-a", crop, cfg, None) != key


def test_each_input_of_a_stacked_crop_changed_alone_changes_the_key():
    """Several views (``stack_views``): every field, the other views' origins, view indices
    and frame names included, changed alone gives another key, and the stacked crop's key is
    not its reference view's."""
    from nerfels.solve.inversion import stack_views

    T = np.eye(4)
    T[:3, 3] = [0.2, 0.0, 0.05]
    crop, cfg = stack_views([_crop(), _crop()], [np.eye(4), T], ("a", "b")), InversionConfig()
    key = inversion_key("model-a", crop, cfg)
    assert key == inversion_key("model-a", stack_views([_crop(), _crop()], [np.eye(4), T], ("a", "b")), cfg)
    assert key != inversion_key("model-a", crop.reference_view(), cfg)
    for f in dataclasses.fields(crop):
        moved = dataclasses.replace(crop, **{f.name: _changed(getattr(crop, f.name))})
        assert inversion_key("model-a", moved, cfg) != key, f.name

"""What a client types or asks, checked before the controller or a panel acts on it:
the Options text (``parse_options``), the keypoint noise (``check_keypoint_noise``) and
the refusal while a solve runs (``SolveBusy``).  Below both the controller and the
panels, so neither imports the other for them."""

from __future__ import annotations

import numpy as np

from nerfels.errors import ConfigError


class SolveBusy(ConfigError):
    """Refused because a solve is running (told to the asking client only)."""


def parse_options(text: str) -> dict[str, str]:
    """``"iters=100, n_select=4"`` -> ``{"iters": "100", "n_select": "4"}``; ConfigError on a bad item."""
    out: dict[str, str] = {}
    for item in (t.strip() for t in text.replace(";", ",").split(",")):
        if not item:
            continue
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"option {item!r}: expected KEY=VALUE (e.g. iters=100)")
        out[key.strip()] = value.strip()
    return out


def check_keypoint_noise(value: float) -> float:
    """``value`` as a float; ConfigError unless it is a finite number >= 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not (np.isfinite(v) and v >= 0):
        raise ConfigError(f"keypoint_noise_px must be a finite number >= 0, got {value!r}")
    return v


__all__ = ["SolveBusy", "check_keypoint_noise", "parse_options"]

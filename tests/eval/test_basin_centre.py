"""``nerfels.eval.basin.basin_centre``, session 12's planted-bug campaign (docs/testing.md,
"Session 12"): a centre that is not finite is refused in one line naming its key, under the
new key and an older file's alike (a NaN centre would put every grid cell's start at NaN)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.eval.basin import CENTRE_KEY, basin_centre


@pytest.mark.parametrize("key", [CENTRE_KEY, "T_query_ref_pnp"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("where", [(0, 3), (1, 1), (3, 3)])
def test_a_centre_that_is_not_finite_is_refused_naming_its_key(key, bad, where):
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.3]
    T[where] = bad
    doc = {"start": "pnp", key: T.tolist()}
    with pytest.raises(ConfigError, match=f"basin.json: {key} must be a finite 4 x 4 pose") as exc:
        basin_centre(doc)
    assert "\n" not in str(exc.value)
    # the finite one is read back exactly
    T[where] = 0.5
    np.testing.assert_array_equal(basin_centre(json.loads(json.dumps({key: T.tolist()})))[0], T)

"""``nerfels.methods.pnp.start_file_sha256``, session 12's planted-bug campaign
(docs/testing.md, "Session 12"): the digest is hashlib's sha256 of *every* byte of the file
(it is read in 1 MiB blocks), so a change past the first block is seen."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from nerfels.errors import ConfigError
from nerfels.methods.pnp import start_file_sha256


@pytest.mark.parametrize("size", [0, 17, 1 << 20, (1 << 20) + 1, 3 * (1 << 20) + 12345])
def test_the_digest_is_of_every_byte(tmp_path, size):
    data = np.random.default_rng(size).integers(0, 256, size, dtype=np.uint8).tobytes()
    path = tmp_path / "start.json"
    path.write_bytes(data)
    assert start_file_sha256(path) == hashlib.sha256(data).hexdigest()
    if size:
        changed = data[:-1] + bytes([data[-1] ^ 1])  # the last byte only
        path.write_bytes(changed)
        assert start_file_sha256(path) == hashlib.sha256(changed).hexdigest() != hashlib.sha256(data).hexdigest()


def test_an_unreadable_start_is_one_line(tmp_path):
    with pytest.raises(ConfigError, match="--start .*missing.json: cannot read it") as exc:
        start_file_sha256(tmp_path / "missing.json")
    assert "\n" not in str(exc.value)

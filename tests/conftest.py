"""Shared test helpers: where the real RGB-D data lives, and a fixture that skips without it.

    def test_something(shared_data):          # a Path; the test skips when it is absent
        seq = open_sequence(shared_data / "hololens-000")

Tests that use the fixture are marked ``shared_data`` automatically, so
``pytest -m "not shared_data"`` deselects them.
"""

from __future__ import annotations

from pathlib import Path

import pytest


def shared_data_dir() -> Path:
    """``../shared/data`` next to the repository root (it may not exist)."""
    return (Path(__file__).resolve().parents[1] / ".." / "shared" / "data").resolve()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared real-data folder; skips the test with the reason when it is absent."""
    path = shared_data_dir()
    if not path.is_dir():
        pytest.skip(f"real RGB-D data not available: {path} is absent")
    return path


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "shared_data" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.shared_data)

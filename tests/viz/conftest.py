"""Fixtures of the viewer tests: ``browser_tools``, the Chromium and chromedriver a
browser test drives (skips without them, unless ``CI`` is set, where ``.ci/run``
installs them and their absence is a failure)."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="module")
def browser_tools():
    from nerfels_viz.viser_app.browser import find_chromium

    found = find_chromium()
    if found is None:
        msg = "chromium and chromedriver are not on PATH (Debian packages chromium, chromium-driver)"
        if os.environ.get("CI"):
            pytest.fail(f"{msg}; CI is set, where .ci/run installs them")
        pytest.skip(msg)
    return found

"""Real headless Chromium at 1400x900 on the viewer showing a recorded planar solve
(with its matches): the verdict ("... than PnP", the errors in cm and deg, the counts)
and the cameras' colour key are in the page and above the fold without scrolling, and
the Images tab shows the evidence image.

Skips when Chromium / chromedriver are absent, unless ``CI`` is set."""

from __future__ import annotations

import time

import pytest

from nerfels_viz.viser_app import ViewerApp
from nerfels_viz.viser_app.browser import DISMISS_TOASTS, Browser

W, H = 96, 72
WINDOW = (1400, 900)

RECT = """
const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
const out = [];
for (let n = walker.nextNode(); n; n = walker.nextNode()) {
  const i = n.nodeValue.indexOf(arguments[0]);
  if (i < 0) continue;
  const range = document.createRange();
  range.setStart(n, i);
  range.setEnd(n, i + arguments[0].length);
  const r = range.getBoundingClientRect();
  if (r.width > 0 && r.height > 0) out.push([r.left, r.top, r.right, r.bottom]);
}
return [out, window.innerWidth, window.innerHeight, document.scrollingElement.scrollTop];
"""


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from nerfels.data.readers import open_sequence
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence
    from nerfels.methods import MethodContext, get_method
    from nerfels.solve.events import Recorder

    root = tmp_path_factory.mktemp("browser_verdict") / "seq"
    write_synthetic_sequence(root, SynthConfig(frames=3, width=W, height=H), progress=False)
    seq = open_sequence(root)
    rec = Recorder(wants={"patches", "matches"})
    res = get_method("planar", MethodContext(features="gt", keypoint_noise_px=1.0, options={"iters": 10})).estimate(
        seq[0], seq[1], [rec])
    assert res.status == "ok", res.reason
    a = ViewerApp(root, history=rec, ref="0", query="1", method="planar", features="gt", port=0)
    yield a
    a.close()


def test_the_verdict_is_above_the_fold_at_1400x900(app, browser_tools, tmp_path):
    verdict = app.gui["verdict"].content
    words = next(w for w in ("better than PnP", "worse than PnP", "same as PnP", "than PnP") if w in verdict)
    with Browser(*WINDOW) as b:
        b.open(app.url)
        b.wait_for_text([words, "matches", "inliers", "median inlier residual", "ground truth", "estimate"],
                        timeout=40)
        time.sleep(2.0)
        b.script(DISMISS_TOASTS)
        b.screenshot(tmp_path / "verdict.png")
        for text in (words, "median inlier residual", "inliers", "ground truth"):
            rects, width, height, scroll = b.script(RECT, text)
            assert rects, text
            left, top, right, bottom = rects[0]
            assert scroll == 0 and 0 <= top and bottom <= height and right <= width, (text, rects[0], height)
        # the Images tab: the evidence image, drawn
        b.script("""for (const el of document.querySelectorAll('button'))
                      if (el.innerText.trim() === 'Images') { el.click(); return true; } return false;""")
        time.sleep(2.0)
        size = b.script("""let best = [0, 0]; for (const im of document.querySelectorAll('img')) {
                             const r = im.getBoundingClientRect(); if (r.width * r.height > best[0] * best[1])
                             best = [r.width, r.height]; } return best;""")
        b.screenshot(tmp_path / "images.png")
    assert size[0] >= 300 and size[1] >= 400, size  # reference over query, about 340 px wide

"""Each tab of the viser app photographed in real Chromium and checked for what it must show.

``shoot_tabs(app, out_dir, must_show)`` opens the app's page in headless Chromium
(``browser.Browser``, Selenium), clicks each tab of the left dock (``TABS``), writes
``OUT/viser-tab-<tab>.png`` and returns a ``TabShot`` per tab with what the page shows:

- ``missing``: the texts of ``must_show[tab]`` (e.g. the verdict's words, a legend's
  names) that are not in the page's visible text;
- ``plots``: every uPlot chart of the tab, its title and legend labels, and from its
  canvas' own pixels (``toDataURL``, so charts below the fold count too):
  ``empty`` (fewer than ``MIN_INK`` coloured pixels in its plotting area: no curve
  drawn), ``clipped`` (dark tick-label ink on the canvas' outermost left column or top
  row: a label cut by the chart's edge, the clipping a chart's pixels can show),
  ``unlabelled`` (a legend entry that is empty or reads "--", or no entry but the
  markers);
- ``images``: the displayed size of each image of the tab (``[w, h]``; an 8-row
  placeholder counts as no image).

``TabShot.problems()`` lists what is wrong in words; the screenshot test
(tests/viz/test_browser_tabs.py) requires none, and the README's screenshots are these
PNGs (``make screenshots``, ``scripts/readme_screenshots.sh``).
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TABS = ("Images", "Nerfels", "Plots", "Solver", "Pull", "Codes", "Basin", "Compare")
MIN_INK = 30  # coloured pixels a chart's plotting area must hold
DARK = 110  # a pixel with all channels below this is text ink
COLOURED = 60  # a pixel whose channels differ by more than this is a curve's colour
MARKERS = ("step", "truth", "PnP", "this step")  # marker series (vertical lines), not curves

PLOTS_JS = """
const out = [];
for (const u of document.querySelectorAll('.uplot')) {
  const c = u.querySelector('canvas'), over = u.querySelector('.u-over');
  if (!c) continue;
  const r = c.getBoundingClientRect(), o = over ? over.getBoundingClientRect() : r;
  if (r.width === 0 || r.height === 0) continue;
  const sx = c.width / r.width, sy = c.height / r.height;
  const title = u.querySelector('.u-title');
  out.push({title: title ? title.innerText : '',
            labels: [...u.querySelectorAll('.u-legend .u-series')].map(s => s.innerText.trim()),
            png: c.toDataURL('image/png'),
            over: [(o.left - r.left) * sx, (o.top - r.top) * sy, o.width * sx, o.height * sy]});
}
return out;
"""
IMAGES_JS = """
return [...document.querySelectorAll('img')].map(im => { const r = im.getBoundingClientRect();
  return [r.width, r.height, im.naturalHeight]; }).filter(v => v[0] > 0 && v[1] > 0);
"""


@dataclass
class PlotCheck:
    """One chart of a tab (module docstring)."""

    title: str
    labels: list[str]
    empty: bool
    clipped: list[str]  # the edges ("left", "top") with tick-label ink on them
    unlabelled: bool


@dataclass
class TabShot:
    """One tab's screenshot and checks (module docstring)."""

    tab: str
    png: Path
    missing: list[str] = field(default_factory=list)
    plots: list[PlotCheck] = field(default_factory=list)
    images: list[list[float]] = field(default_factory=list)

    def problems(self) -> list[str]:
        """What is wrong with the tab, in words (empty: nothing)."""
        out = [f"{self.tab}: the page does not show {t!r}" for t in self.missing]
        for p in self.plots:
            what = [w for w, bad in (("no curve drawn", p.empty), ("an unlabelled series", p.unlabelled)) if bad]
            what += [f"tick labels clipped at the {e} edge" for e in p.clipped]
            out += [f"{self.tab}: chart {p.title!r}: {w} (legend {p.labels})" for w in what]
        return out


def decode_png(data_url: str) -> np.ndarray:
    """``[H, W, 4]`` uint8 of a ``data:image/png;base64,...`` URL (a canvas' ``toDataURL``)."""
    import base64

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(base64.b64decode(data_url.split(",", 1)[1]))).convert("RGBA"))


def check_chart(rgba: np.ndarray, over) -> tuple[bool, list[str]]:
    """``(empty, clipped edges)`` of one chart from its canvas' pixels ``rgba [H, W, 4]``
    (transparent over the page's white) and ``over``, its plotting area ``[left, top,
    w, h]`` in canvas pixels (module docstring)."""
    a = rgba[..., 3:4].astype(np.float64) / 255.0
    img = (a * rgba[..., :3] + (1 - a) * 255.0).astype(np.int32)  # composited on white
    l, t, w, h = (int(round(v)) for v in over)
    area = img[max(t, 0):t + h, max(l, 0):l + w]
    empty = int(((area.max(-1) - area.min(-1)) > COLOURED).sum()) < MIN_INK
    dark = (img < DARK).all(-1)
    clipped = [edge for edge, line in (("left", dark[:, 0]), ("top", dark[0, :])) if line.any()]
    return empty, clipped


def open_tab(b, tab: str, timeout: float = 60.0) -> None:
    """Click the dock's tab ``tab`` and wait until it is the selected one."""
    from selenium.webdriver.common.by import By

    el = b.driver.find_elements(By.XPATH, f"//*[@role='tab'][normalize-space()='{tab}']")
    if not el:
        raise RuntimeError(f"the page has no tab {tab!r}")
    el[0].click()
    deadline = time.monotonic() + timeout
    while el[0].get_attribute("aria-selected") != "true":
        if time.monotonic() > deadline:
            raise TimeoutError(f"tab {tab!r} was not selected within {timeout} s")
        time.sleep(0.2)


def shoot_tab(b, tab: str, out: Path, must_show=(), wait: float = 2.0) -> TabShot:
    """Open ``tab``, photograph it to ``out`` and check it (module docstring)."""
    from nerfels_viz.viser_app.browser import DISMISS_TOASTS

    open_tab(b, tab)
    time.sleep(wait)
    b.script(DISMISS_TOASTS)
    b.script("for (const el of document.querySelectorAll('*')) if (el.scrollTop) el.scrollTop = 0;")
    time.sleep(0.3)
    b.screenshot(out)
    text = b.script("return document.body ? document.body.innerText : '';") or ""
    shot = TabShot(tab, out, missing=[t for t in must_show if t not in text])
    shot.images = [[w, h] for w, h, natural in b.script(IMAGES_JS) if natural > 8]
    for info in b.script(PLOTS_JS):  # each chart's own canvas: no scrolling, no WebGL frame per chart
        empty, clipped = check_chart(decode_png(info["png"]), info["over"])
        curves = [lab for lab in info["labels"] if lab not in MARKERS]
        unlabelled = not curves or any(lab in ("", "--") for lab in info["labels"])
        shot.plots.append(PlotCheck(info["title"], info["labels"], empty, clipped, unlabelled))
    return shot


def shoot_tabs(app, out_dir: str | Path, must_show: dict[str, list[str]] | None = None, tabs=TABS,
               size: tuple[int, int] = (1400, 900), wait: float = 2.0, timeout: float = 180.0) -> list[TabShot]:
    """Photograph and check each of ``tabs`` of ``app`` (a ``ViewerApp``) into
    ``out_dir/viser-tab-<tab>.png`` (module docstring); ``timeout``: seconds Chromium
    may take to answer (a loaded machine renders the software-WebGL page slowly)."""
    from nerfels_viz.viser_app.browser import Browser

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    must_show = must_show or {}
    with Browser(*size, timeout=timeout) as b:
        b.open(app.url)
        b.wait_for_text(["Run", "Step", *TABS], timeout=timeout)
        time.sleep(wait)
        return [shoot_tab(b, tab, out / f"viser-tab-{tab.lower()}.png", must_show.get(tab, ()), wait)
                for tab in tabs]


__all__ = ["TABS", "TabShot", "PlotCheck", "check_chart", "open_tab", "shoot_tab", "shoot_tabs"]

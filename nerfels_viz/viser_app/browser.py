"""A headless Chromium session driven with Selenium, for the real-browser test and the
README screenshots of the app: load a page, wait for the React client to render, take
a PNG screenshot, read the DOM.  Chromium's own ``--screenshot`` /
``--virtual-time-budget`` never finishes on viser's page (its websocket and render loop
keep the page busy), so a WebDriver session is used instead.

    python -m nerfels_viz.viser_app.browser http://127.0.0.1:8080 out.png --wait 8

Needs ``chromium`` and ``chromedriver`` on PATH (Debian packages ``chromium`` and
``chromium-driver``); Selenium is told both paths, so it never downloads a driver.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

CHROMIUM_ARGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--enable-unsafe-swiftshader")  # software WebGL for the 3D canvas


def find_chromium() -> tuple[str, str] | None:
    """(chromium, chromedriver) paths, or None when either is missing."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    driver = shutil.which("chromedriver")
    return (chromium, driver) if chromium and driver else None


class Browser:
    """One headless Chromium session with a fresh profile
    (``with Browser() as b: b.open(url); b.screenshot(path)``).

    Args:
        width, height: the window size in pixels.
        chromium, chromedriver: the binaries (default: found on PATH).
        timeout: seconds a page load or script may take.
    """

    def __init__(self, width: int = 1280, height: int = 800, chromium: str | None = None,
                 chromedriver: str | None = None, timeout: float = 30.0):
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        found = find_chromium()
        if (chromium is None or chromedriver is None) and found is None:
            raise FileNotFoundError("chromium and chromedriver must be on PATH (Debian: chromium, chromium-driver)")
        chromium, chromedriver = chromium or found[0], chromedriver or found[1]
        self._profile = tempfile.TemporaryDirectory(prefix="nerfels-chromium-")
        options = webdriver.ChromeOptions()
        options.binary_location = chromium
        for arg in (*CHROMIUM_ARGS, f"--window-size={width},{height}", f"--user-data-dir={self._profile.name}"):
            options.add_argument(arg)
        try:
            self.driver = webdriver.Chrome(options=options, service=Service(executable_path=chromedriver))
            self.driver.set_page_load_timeout(timeout)
            self.driver.set_script_timeout(timeout)
        except BaseException:
            self._profile.cleanup()
            raise

    def open(self, url: str) -> None:
        self.driver.get(url)

    def script(self, js: str, *args):
        """Run ``js`` (a function body; ``arguments[i]`` are ``args``) in the page; its return value."""
        return self.driver.execute_script(js, *args)

    def source(self) -> str:
        """The current DOM, serialised."""
        return self.driver.page_source

    def wait_for_text(self, texts, timeout: float = 20.0) -> float:
        """Wait until every string in ``texts`` is in the page's visible text; seconds waited."""
        from selenium.common.exceptions import TimeoutException
        from selenium.webdriver.support.ui import WebDriverWait

        def body(driver) -> str:
            return driver.execute_script("return document.body ? document.body.innerText : '';") or ""

        t0 = time.monotonic()
        try:
            WebDriverWait(self.driver, timeout, poll_frequency=0.2).until(lambda d: all(t in body(d) for t in texts))
        except TimeoutException:
            missing = [t for t in texts if t not in body(self.driver)]
            raise TimeoutError(f"page text lacks {missing} after {timeout} s") from None
        return time.monotonic() - t0

    def screenshot(self, path: str | Path | None = None) -> bytes:
        """PNG bytes of the window (also written to ``path`` when given)."""
        png = self.driver.get_screenshot_as_png()
        if path is not None:
            Path(path).write_bytes(png)
        return png

    def close(self) -> None:
        """End the session and chromedriver (``quit``) and remove the profile."""
        try:
            self.driver.quit()
        finally:
            self._profile.cleanup()

    def __enter__(self) -> "Browser":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


DISMISS_TOASTS = """
for (const el of document.querySelectorAll('.mantine-Notification-root, [class*="Notification-root"]')) el.remove();
"""
"""JS removing viser's notifications (the 'software WebGL' notice covers the scene in screenshots)."""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Screenshot a page (e.g. the nerfels viser app) with headless Chromium.")
    p.add_argument("url")
    p.add_argument("out", help="PNG to write")
    p.add_argument("--wait", type=float, default=8.0, help="seconds to let the page render (default 8)")
    p.add_argument("--size", default="1280x800", help="window WIDTHxHEIGHT (default 1280x800)")
    p.add_argument("--text", action="append", default=[], help="wait until this text is on the page (repeatable)")
    a = p.parse_args(argv)
    w, h = (int(v) for v in a.size.lower().split("x"))
    with Browser(w, h) as b:
        b.open(a.url)
        if a.text:
            b.wait_for_text(a.text)
        time.sleep(a.wait)
        b.script(DISMISS_TOASTS)
        time.sleep(0.5)
        b.screenshot(a.out)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Drive a headless Chromium through chromedriver's W3C WebDriver HTTP protocol (urllib only).

For the real-browser test and the README screenshots of the app: load a page, wait
for the React client to render, take a PNG screenshot, read the DOM.  Chromium's own
``--screenshot`` / ``--virtual-time-budget`` never finishes on viser's page (its
websocket and render loop keep the page busy), so a WebDriver session is used instead.

    python -m nerfels_viz.viser_app.browser http://127.0.0.1:8080 out.png --wait 8

Needs ``chromium`` and ``chromedriver`` on PATH (Debian packages ``chromium`` and
``chromium-driver``).
"""

from __future__ import annotations

import argparse
import base64
import json
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

from nerfels.jsonio import dumps

CHROMIUM_ARGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--enable-unsafe-swiftshader")  # software WebGL for the 3D canvas


def find_chromium() -> tuple[str, str] | None:
    """(chromium, chromedriver) paths, or None when either is missing."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    driver = shutil.which("chromedriver")
    return (chromium, driver) if chromium and driver else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Browser:
    """One headless Chromium session (``with Browser() as b: b.open(url); b.screenshot(path)``).

    Args:
        width, height: the window size in pixels.
        chromium, chromedriver: the binaries (default: found on PATH).
    """

    def __init__(self, width: int = 1280, height: int = 800, chromium: str | None = None,
                 chromedriver: str | None = None, timeout: float = 30.0):
        found = find_chromium()
        if (chromium is None or chromedriver is None) and found is None:
            raise FileNotFoundError("chromium and chromedriver must be on PATH (Debian: chromium, chromium-driver)")
        chromium, chromedriver = chromium or found[0], chromedriver or found[1]
        self.timeout = timeout
        self._profile = tempfile.TemporaryDirectory(prefix="nerfels-chromium-")
        port = _free_port()
        self._driver = subprocess.Popen([chromedriver, f"--port={port}"], stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL)
        self._base = f"http://127.0.0.1:{port}"
        self.session = None
        try:
            deadline = time.monotonic() + timeout
            while True:
                try:
                    self._call("GET", "/status")
                    break
                except (urllib.error.URLError, ConnectionError, OSError):
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"chromedriver did not answer within {timeout} s") from None
                    time.sleep(0.05)
            args = [*CHROMIUM_ARGS, f"--window-size={width},{height}", f"--user-data-dir={self._profile.name}"]
            caps = {"capabilities": {"alwaysMatch": {"browserName": "chrome",
                                                     "goog:chromeOptions": {"binary": chromium, "args": args}}}}
            self.session = self._call("POST", "/session", caps)["sessionId"]
        except BaseException:
            self.close()
            raise

    def _call(self, method: str, path: str, body: dict | None = None):
        data = None if body is None else dumps(body).encode()
        req = urllib.request.Request(self._base + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                return json.loads(r.read())["value"]
        except urllib.error.HTTPError as exc:  # WebDriver errors come as JSON bodies
            raise RuntimeError(f"webdriver {method} {path}: {exc.read().decode('utf-8', 'replace')[:500]}") from None

    def _s(self, path: str) -> str:
        return f"/session/{self.session}{path}"

    def open(self, url: str) -> None:
        self._call("POST", self._s("/url"), {"url": url})

    def script(self, js: str, *args):
        """Run ``js`` (a function body; ``arguments[i]`` are ``args``) in the page; its return value."""
        return self._call("POST", self._s("/execute/sync"), {"script": js, "args": list(args)})

    def source(self) -> str:
        """The current DOM, serialised."""
        return self._call("GET", self._s("/source"))

    def wait_for_text(self, texts, timeout: float = 20.0) -> float:
        """Wait until every string in ``texts`` is in the page's visible text; seconds waited."""
        t0 = time.monotonic()
        while True:
            body = self.script("return document.body ? document.body.innerText : '';") or ""
            if all(t in body for t in texts):
                return time.monotonic() - t0
            if time.monotonic() - t0 > timeout:
                missing = [t for t in texts if t not in body]
                raise TimeoutError(f"page text lacks {missing} after {timeout} s")
            time.sleep(0.2)

    def screenshot(self, path: str | Path | None = None) -> bytes:
        """PNG bytes of the window (also written to ``path`` when given)."""
        png = base64.b64decode(self._call("GET", self._s("/screenshot")))
        if path is not None:
            Path(path).write_bytes(png)
        return png

    def close(self) -> None:
        try:
            if self.session is not None:
                self._call("DELETE", self._s(""))
        except Exception:  # the driver may already be gone; the process is stopped below
            pass
        self.session = None
        if self._driver.poll() is None:
            self._driver.terminate()
            try:
                self._driver.wait(5)
            except subprocess.TimeoutExpired:
                self._driver.kill()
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

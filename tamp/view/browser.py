"""Screenshots of the viewer through a real headless Chromium (playwright driving the system's browser).

Playwright's own browser download is not needed: :func:`find_chromium` takes
``$TAMP_CHROMIUM``, else ``chromium`` or ``chromium-browser`` on the ``PATH``
(Debian: ``apt-get install chromium``).  WebGL runs on SwiftShader, so no
GPU is needed.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tamp.errors import SpecError, TampError

CHROMIUM_ARGS = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--no-sandbox")
INSTALL_HINT = 'install one: apt-get install chromium, and pip install -e ".[view]"'


def find_chromium() -> str | None:
    """Path of a Chromium to drive, or None."""
    env = os.environ.get("TAMP_CHROMIUM")
    if env:
        return env if Path(env).is_file() else None
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


class Browser:
    """A headless Chromium page on ``url`` (a context manager); ``errors`` collects what the page logs as errors,
    ``requests`` the URLs it asked for."""

    def __init__(self, url: str, *, width: int = 1280, height: int = 800, timeout_s: float = 120.0) -> None:
        exe = find_chromium()
        if exe is None:
            raise SpecError(f"no Chromium found for a screenshot; {INSTALL_HINT}")
        try:
            from playwright.sync_api import Error as PlaywrightError
            from playwright.sync_api import sync_playwright
        except ImportError:
            raise SpecError(f"playwright is not installed; {INSTALL_HINT}") from None
        self.errors: list[str] = []
        self.requests: list[str] = []
        """Every URL the page asked for (a ``--html`` page asks for none outside itself: ``data:``, ``blob:``)."""
        self.timeout_s = timeout_s
        self._pw = sync_playwright().start()
        try:
            self._browser = self._pw.chromium.launch(executable_path=exe, headless=True, args=list(CHROMIUM_ARGS))
            self.page: Any = self._browser.new_page(viewport={"width": width, "height": height})
            self.page.set_default_timeout(timeout_s * 1000)  # a software renderer on a busy machine is slow
            self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
            self.page.on("pageerror", lambda e: self.errors.append(str(e)))
            self.page.on("request", lambda r: self.requests.append(r.url))
            self.goto(url)
        except PlaywrightError as exc:
            self.close()
            raise TampError(f"the browser did not start for {url}: {str(exc).splitlines()[0]}") from None
        except BaseException:
            self.close()
            raise

    def goto(self, url: str) -> None:
        """Load ``url`` (the viewer's, or a ``--html`` page's ``file://`` URL) and wait for its 3-D canvas."""
        from playwright.sync_api import Error as PlaywrightError

        try:
            self.page.goto(url, timeout=self.timeout_s * 1000)
            self.page.wait_for_selector("canvas", timeout=self.timeout_s * 1000)
            # The client's "software WebGL detected" toast would sit on every picture.
            self.page.add_style_tag(content=".mantine-Notifications-root { display: none !important; }")
        except PlaywrightError as exc:
            raise TampError(f"the browser did not load the viewer at {url}: {str(exc).splitlines()[0]}") from None

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def settled_png(self, *, min_s: float = 1.0, timeout_s: float = 15.0, ready: Callable[[bytes], bool] | None = None
                    ) -> bytes:  # fmt: skip
        """A screenshot once two in a row are the same (at least ``min_s`` after asking) and ``ready`` says yes."""
        t0 = time.monotonic()
        last = b""
        while True:
            time.sleep(0.4)
            png: bytes = self.page.screenshot()
            steady = png == last and time.monotonic() - t0 >= min_s
            if (steady and (ready is None or ready(png))) or time.monotonic() - t0 > timeout_s:
                return png
            last = png

    def close(self) -> None:
        browser = getattr(self, "_browser", None)
        if browser is not None:
            browser.close()
        self._pw.stop()

"""Headless Debian chromium for the page tests (report, viewer), driven by Playwright.

    with chromium_page() as page:
        page.goto(url)

The browser is the system's `/usr/bin/chromium` (Playwright's own download is never used);
WebGL runs on SwiftShader so the tests exercise a real GL pipeline without a GPU. Requests
that leave 127.0.0.1 (or file:// / data:) are recorded in `page.outside_requests` and
aborted, so a test can assert the page loads nothing from the internet.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from urllib.parse import urlparse

import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run", "--disable-quic", "--autoplay-policy=no-user-gesture-required",
]
LOCAL_HOSTS = {"127.0.0.1", "localhost"}


def require_chromium() -> None:
    """Skip (with the install command) when chromium or Playwright is missing."""
    if shutil.which("chromium") is None:
        pytest.skip("Debian chromium is not installed (apt-get install -y chromium; .ci/run does it)")
    pytest.importorskip("playwright.sync_api")


def _is_local(url: str) -> bool:
    parsed = urlparse(url)
    return parsed.scheme in {"data", "blob", "file", "about"} or parsed.hostname in LOCAL_HOSTS


@contextmanager
def chromium_page(width: int = 960, height: int = 720) -> Iterator:
    """A Playwright page in headless chromium; non-local requests are aborted and listed in
    `page.outside_requests`, console errors in `page.console_errors`."""
    require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.outside_requests = []
            page.console_errors = []

            def route(r):
                if _is_local(r.request.url):
                    r.continue_()
                else:
                    page.outside_requests.append(r.request.url)
                    r.abort()

            page.route("**/*", route)
            page.on("console", lambda m: m.type == "error" and page.console_errors.append(m.text))
            page.on("pageerror", lambda e: page.console_errors.append(str(e)))
            yield page
        finally:
            browser.close()

"""A web page in real headless Chromium (Debian's `chromium`, driven by Playwright; no browser download), and what
a screenshot of it shows."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

# software rendering on a machine without a GPU: Rerun's viewer needs WebGL, which SwiftShader gives
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader"]


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def colourful_fraction(png: Path) -> float:
    """The share of strongly coloured pixels (HSV saturation and value both above 0.5). Rerun's own interface, its
    splash and its empty welcome screen are greys with a little blue; a camera image, heightmap or colour map is not."""
    import cv2

    hsv = cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2HSV)
    return float(((hsv[..., 1] > 127) & (hsv[..., 2] > 127)).mean())


def pixel_spread(png: Path) -> float:
    import cv2

    return float(np.asarray(cv2.imread(str(png)), dtype=np.float32).std())


def screenshots(urls: list[tuple[str, Path]], settle_s: float = 25.0, until=None, timeout_s: float = 240.0,
                size=(1400, 900)) -> list[str]:
    """Open each url in turn in one headless Chromium page and screenshot it once `until(png)` holds (or after
    `timeout_s`), at least `settle_s` after the page loaded; the page's console errors come back."""
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium(), headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": size[0], "height": size[1]})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            for url, png in urls:
                page.goto(url, timeout=timeout_s * 1000)
                page.wait_for_selector("canvas", timeout=timeout_s * 1000)
                start = time.monotonic()
                time.sleep(settle_s)
                while True:
                    page.screenshot(path=str(png), timeout=timeout_s * 1000)
                    if until is None or until(png) or time.monotonic() - start > timeout_s:
                        break
                    time.sleep(5.0)
        finally:
            browser.close()
    return errors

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


def screenshots(urls: list[tuple[str, Path]], until=None, timeout_s: float = 480.0, every_s: float = 10.0,
                size=(1400, 900)) -> list[str]:
    """Open each url in turn in one headless Chromium page and screenshot it every `every_s` until `until(png)`
    holds (or `timeout_s` has passed: the last screenshot stays); the page's console errors come back. Loading the
    viewer's WebAssembly takes Chromium's software renderer about 20 s on an idle machine, minutes on a loaded one."""
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium(), headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": size[0], "height": size[1]})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            for url, png in urls:
                start = time.monotonic()
                page.goto(url, timeout=timeout_s * 1000, wait_until="commit")
                while True:
                    time.sleep(every_s)
                    page.screenshot(path=str(png), timeout=timeout_s * 1000)
                    if until is None or until(png) or time.monotonic() - start > timeout_s:
                        break
        finally:
            browser.close()
    return errors

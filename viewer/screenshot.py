"""The viewer in headless Debian chromium (SwiftShader WebGL, through playwright): screenshots.

``screenshot(result_dir, png_path)`` serves a result on 127.0.0.1 (a free port), opens it,
waits until the heatmap shows and writes the page. The helpers (the browser, the canvas's
pixels, the heatmap check, waiting) serve the browser tests too. It needs the ``playwright``
package and ``/usr/bin/chromium`` (``apt-get install chromium``; never ``playwright install``).
"""

from __future__ import annotations

import contextlib
import io
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from viewer.settings import ViewSettings

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ("--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run", "--disable-sync")
VIEWPORT = {"width": 1280, "height": 640}
PANEL_PX = 420          # the control panel on the right (control_width="large"); the canvas is left of it


@contextlib.contextmanager
def headless_chromium() -> Iterator:
    """A playwright ``Browser`` on Debian's chromium, closed on exit."""
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        raise FileNotFoundError(f"{CHROMIUM}: not installed (apt-get install chromium)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        try:
            yield browser
        finally:
            browser.close()


def scene_pixels(page) -> np.ndarray:
    """(H, W, 3) int16 RGB of the canvas left of the control panel."""
    import matplotlib.image

    size = page.viewport_size
    png = page.screenshot(clip={"x": 0, "y": 0, "width": size["width"] - PANEL_PX, "height": size["height"]})
    img = matplotlib.image.imread(io.BytesIO(png), format="png")
    return (img[..., :3] * 255).round().astype(np.int16)


def heatmap_visible(img: np.ndarray, cmap: str = "viridis") -> bool:
    """The canvas shows the colormap: coloured wall, in its hues, from both ends of it.

    Shading changes brightness (and the lights tint a little), so pixels are compared by
    chromaticity; the purple and the green-yellow ends must both be present.
    """
    from viewer.colors import colormap_lut

    rgb = img.reshape(-1, 3).astype(float)
    sat = rgb[rgb.max(1) - rgb.min(1) > 30]
    if len(sat) < 0.05 * len(rgb):
        return False
    lut = colormap_lut(cmap).astype(float)
    chroma = sat / np.maximum(sat.sum(1, keepdims=True), 1)
    d = np.linalg.norm(chroma[:, None, :] - (lut / lut.sum(1, keepdims=True))[None, ::4], axis=2).min(1)
    purple = (sat[:, 2] > sat[:, 1]).mean()
    green_yellow = (sat[:, 1] > sat[:, 2]).mean()
    return bool((d < 0.06).sum() > 0.01 * len(rgb) and purple > 0.02 and green_yellow > 0.02)


def wait_for(predicate: Callable[[], object], timeout_s: float, what: str, step_s: float = 0.3):
    """Poll ``predicate`` until it returns an array or something true; return that.

    Raises:
        TimeoutError: after ``timeout_s``, naming ``what`` was awaited.
    """
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout_s:
        out = predicate()
        if isinstance(out, np.ndarray) or bool(out):
            return out
        time.sleep(step_s)
    raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def save_page(page, png_path: str | Path) -> Path:
    """Close the "Software WebGL" notice, let the labels lay out, write the page atomically."""
    png_path = Path(png_path)
    with contextlib.suppress(Exception):      # no notice: nothing to close
        page.locator(".mantine-Notification-root button").first.click(timeout=3000)
    time.sleep(2.0)                           # labels lay out a moment later
    tmp = png_path.with_name(png_path.stem + ".part.png")
    page.screenshot(path=str(tmp))
    tmp.replace(png_path)
    return png_path


def screenshot(result_dir: str | Path, png_path: str | Path, *, viewport: dict | None = None,
               timeout_s: float = 120.0, settings: ViewSettings = ViewSettings()) -> Path:
    """Serve ``result_dir``, open it in headless chromium, wait for the heatmap, save ``png_path``.

    Args:
        result_dir: a result folder (ctc/, score/, recon/) or its score folder.
        png_path: where the PNG goes (written to a ``.part.png`` first, then renamed).
        viewport: page size in px, ``{"width", "height"}``; defaults to ``VIEWPORT``.
        timeout_s: how long to wait for the heatmap to show.
    Raises:
        InputError: a missing or corrupt file in ``result_dir``.
        TimeoutError: the heatmap did not show within ``timeout_s``.
    """
    from viewer.app import serve

    app = serve(result_dir, host="127.0.0.1", port=0, block=False, settings=settings)
    try:
        with headless_chromium() as browser:
            page = browser.new_page(viewport=viewport or VIEWPORT)
            page.goto(app.url)
            page.wait_for_selector("canvas", timeout=60_000)
            wait_for(lambda: heatmap_visible(scene_pixels(page), settings.cmap), timeout_s,
                     "the heatmap in the canvas")
            return save_page(page, png_path)
    finally:
        app.stop()

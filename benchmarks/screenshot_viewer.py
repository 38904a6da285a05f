"""Screenshot of the viewer on a result folder, for the README (headless Debian chromium).

    .venv/bin/python benchmarks/screenshot_viewer.py demo_out/result docs/img/viewer_phantom.png

Serves the result on 127.0.0.1 (a free port), opens it in chromium with SwiftShader WebGL
through playwright, waits until the heatmap shows, and saves the page.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    from playwright.sync_api import sync_playwright

    from tests.test_viewer_browser import ARGS, CHROMIUM, VIEWPORT, _scene, _wait, heatmap_visible
    from viewer.app import serve

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result", type=Path)
    ap.add_argument("png", type=Path)
    args = ap.parse_args()
    app = serve(args.result, port=0, block=False)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(app.url)
            page.wait_for_selector("canvas", timeout=60_000)
            _wait(lambda: heatmap_visible(_scene(page)), 120, "the heatmap in the canvas")
            with contextlib.suppress(Exception):      # the "Software WebGL" notice
                page.locator(".mantine-Notification-root button").first.click(timeout=3000)
            time.sleep(2.0)                           # labels lay out a moment later
            tmp = args.png.with_suffix(".part.png")
            page.screenshot(path=str(tmp))
            tmp.replace(args.png)
            browser.close()
    finally:
        app.stop()
    print(f"wrote {args.png}")


if __name__ == "__main__":
    main()

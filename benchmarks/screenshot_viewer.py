"""Screenshots of the viewer on a result folder, for the README (headless Debian chromium).

    .venv/bin/python benchmarks/screenshot_viewer.py demo_out/result docs/img/viewer_phantom.png
    .venv/bin/python benchmarks/screenshot_viewer.py demo_out/result docs/img/scope_vs_ct.png --scope

Serves the result on 127.0.0.1 (a free port), opens it in chromium with SwiftShader WebGL
through playwright, waits until the heatmap shows, and saves the page (``tests.fixtures.screenshot``).
With ``--scope``: selects the matcher's match and saves the page; then ``*_flown.png``, the
page after *Fly to the registered scope*, and ``*_pair.png``, the frame and the CT rendering
side by side as the panel downloads it; prints the times and the line-up figure.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def scope_screenshot(result: Path, png: Path, *, method: str, timeout_s: float) -> None:
    from colonmatch.viewer.app import serve
    from tests.fixtures.screenshot import (
        headless_chromium,
        save_page,
        scene_pixels,
        wait_for,
    )

    t0 = time.perf_counter()
    app = serve(result, port=0, block=False)
    try:
        if app.scope is None:
            raise SystemExit(f"no scope-vs-CT panel: {app.panel_notes}")
        with headless_chromium() as browser:
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.goto(app.url)
            page.wait_for_selector("canvas", timeout=60_000)
            # The colon in colour (any method's colours: the panel's method is cpd at first,
            # whose demo heatmap is mostly one end of the colormap).
            wait_for(lambda: _coloured(scene_pixels(page)), timeout_s, "the heatmap")
            t_heatmap = time.perf_counter() - t0
            app.set_method(method)
            t1 = time.perf_counter()
            app.select(app.scores.best)
            t_side = time.perf_counter() - t1
            time.sleep(2.0)
            save_page(page, png)
            page.get_by_role("button", name="Fly to the registered scope").click()
            time.sleep(4.0)
            save_page(page, png.with_name(png.stem + "_flown.png"))
            pair = png.with_name(png.stem + "_pair.png")
            pair.write_bytes(app.scope.side_by_side_png())
            print(f"heatmap {t_heatmap:.1f} s after serve (server ready {app.open_time_s:.1f} s); "
                  f"side by side {t_side:.2f} s on the server (render "
                  f"{1000 * app.scope.render_s:.0f} ms); {app.scope.figure.content}")
            print(f"wrote {png} (and _flown, _pair)")
    finally:
        app.stop()


def _coloured(img) -> bool:
    return bool(((img.max(2) - img.min(2)) > 30).mean() > 0.05)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result", type=Path, help="a result folder (ctc/, score/, recon/)")
    ap.add_argument("png", type=Path, help="the PNG to write")
    ap.add_argument("--timeout-s", type=float, default=120.0, help="wait this long for the heatmap")
    ap.add_argument("--scope", action="store_true", help="the scope-vs-CT view of the match")
    ap.add_argument("--method", default="matcher", help="with --scope: whose match")
    args = ap.parse_args()
    if args.scope:
        scope_screenshot(args.result, args.png, method=args.method, timeout_s=args.timeout_s)
        return

    from tests.fixtures.screenshot import screenshot

    png = screenshot(args.result, args.png, timeout_s=args.timeout_s)
    print(f"wrote {png}")


if __name__ == "__main__":
    main()

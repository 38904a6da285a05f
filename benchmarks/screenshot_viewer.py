"""Screenshot of the viewer on a result folder, for the README (headless Debian chromium).

    .venv/bin/python benchmarks/screenshot_viewer.py demo_out/result docs/img/viewer_phantom.png

Serves the result on 127.0.0.1 (a free port), opens it in chromium with SwiftShader WebGL
through playwright, waits until the heatmap shows, and saves the page (``viewer.screenshot``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result", type=Path, help="a result folder (ctc/, score/, recon/)")
    ap.add_argument("png", type=Path, help="the PNG to write")
    ap.add_argument("--timeout-s", type=float, default=120.0, help="wait this long for the heatmap")
    args = ap.parse_args()

    from viewer.screenshot import screenshot

    png = screenshot(args.result, args.png, timeout_s=args.timeout_s)
    print(f"wrote {png}")


if __name__ == "__main__":
    main()

"""Calibrate a colonoscope from checkerboard views and compare with the true camera.

    python examples/06_calibrate.py OUT_DIR [--model opencv|pinhole|fisheye]

Renders 15 views of a 9x6 board of 10 mm squares with a known camera (what a user films
before a procedure), calibrates from them as `colonmatch calibrate OUT_DIR/frames --board 9x6
--square 10 --out OUT_DIR/intrinsics.json` does, and prints the RMS reprojection error and
the recovered focal lengths and principal point against the truth.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import colonmatch
from data_tools.checkerboard import render_checkerboard, write_checkerboard


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--model", default="opencv", choices=["opencv", "pinhole", "fisheye"])
    a = ap.parse_args()
    views = render_checkerboard(model=a.model, n_views=15, seed=0)
    write_checkerboard(a.out, views)
    result = colonmatch.calibrate(a.out / "frames", board=(9, 6), square_mm=10.0, model=a.model)
    true, k = views.intrinsics, result.intrinsics
    print(f"{result.n_views} views, RMS reprojection error {result.rms_px:.3f} px")
    for name in ("fx", "fy", "cx", "cy"):
        t, e = getattr(true, name), getattr(k, name)
        print(f"  {name}: true {t:.2f}, calibrated {e:.2f} ({100 * (e - t) / t:+.2f} %)")


if __name__ == "__main__":
    main()

"""Calibrate a colonoscope from checkerboard views and save its intrinsics.

    python examples/06_calibrate.py FRAMES --board 9x6 --square 10 [--model opencv|pinhole|fisheye]
                                    [--out K.json] [--truth TRUE_K.json]

FRAMES is a folder of images (or a video) of a checkerboard filmed with the scope before a
procedure; ``--board`` counts inner corners. Prints the RMS reprojection error and the
calibrated focal lengths and principal point (against a known camera with ``--truth``), and
writes the intrinsics JSON that ``colonmatch reconstruct --intrinsics`` reads, as
``colonmatch calibrate FRAMES --board 9x6 --square 10 --out K.json`` does.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import colonmatch
from colonmatch.io.intrinsics import read_intrinsics, write_intrinsics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("frames", type=Path)
    ap.add_argument("--board", default="9x6", help="inner corners, COLSxROWS")
    ap.add_argument("--square", type=float, default=10.0, help="square size in mm")
    ap.add_argument("--model", default="opencv", choices=["opencv", "pinhole", "fisheye"])
    ap.add_argument("--out", type=Path, help="where to write the intrinsics JSON")
    ap.add_argument("--truth", type=Path, help="the true intrinsics JSON, to compare with")
    a = ap.parse_args()
    cols, rows = (int(v) for v in a.board.lower().split("x"))
    result = colonmatch.calibrate(a.frames, board=(cols, rows), square_mm=a.square, model=a.model)
    k = result.intrinsics
    true = read_intrinsics(a.truth) if a.truth else None
    print(f"{result.n_views} views, RMS reprojection error {result.rms_px:.3f} px")
    for name in ("fx", "fy", "cx", "cy"):
        e = getattr(k, name)
        if true is None:
            print(f"  {name}: {e:.2f}")
        else:
            t = getattr(true, name)
            print(f"  {name}: true {t:.2f}, calibrated {e:.2f} ({100 * (e - t) / t:+.2f} %)")
    if a.out:
        write_intrinsics(a.out, k)
        print(f"intrinsics: {a.out}")


if __name__ == "__main__":
    main()

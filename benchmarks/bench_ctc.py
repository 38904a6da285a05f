"""Benchmark: a 512 x 512 x 400 CT to 370 patches; prints wall time and peak memory.

Issue 3 asks for under 30 s and under 4 GB peak on 2 cores. The CT is synthetic but sized and
shaped like an abdominal CTC scan: 0.7 x 0.7 x 1.0 mm voxels, a body ellipse with air around
it and -3024 HU outside the scan circle, a distended colon (a ring of 22 mm radius with
haustral folds, about 1 l), two lung bases cut by the top slice and bowel-gas bubbles. The run
happens in a fresh process so that its peak RSS is the stage's own, reading the file included.

    .venv/bin/python benchmarks/bench_ctc.py [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.special import ndtr

SHAPE_ZYX = (400, 512, 512)
SPACING_XYZ = (0.7, 0.7, 1.0)
RING_R_MM, TUBE_R_MM, FOLD_EVERY_MM, FOLD_H_MM = 110.0, 22.0, 30.0, 5.0


def _slice_hu(k: int, x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """HU of axial slice ``k`` (Y, X): signed distances to each air region, blurred edges."""
    z = k * SPACING_XYZ[2] - 200.0
    # Colon: a ring in the coronal (x, z) plane; folds narrow it every FOLD_EVERY_MM.
    rho = np.hypot(x, z)
    phi = np.arctan2(z, x)
    fold = FOLD_H_MM * np.cos(np.pi * RING_R_MM * phi / FOLD_EVERY_MM) ** 16
    d = np.hypot(rho - RING_R_MM, y) - (TUBE_R_MM - fold)
    # Lung bases above the colon, cut by the top slice; two bowel-gas bubbles.
    for cx in (-80.0, 80.0):
        d = np.minimum(d, np.sqrt(((x - cx) / 60) ** 2 + ((y + 10) / 70) ** 2 + ((z - 230) / 70) ** 2) * 60 - 60)
    for c in ((30.0, -40.0, 20.0), (-20.0, 50.0, -40.0)):
        d = np.minimum(d, np.sqrt((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) - 12.0)
    d = np.minimum(d, (1.0 - np.hypot(x / 170.0, y / 125.0)) * 125.0)   # outside the body: air
    hu = -1000.0 + 1040.0 * ndtr(d / 0.7) + rng.normal(0.0, 20.0, d.shape)
    hu[np.hypot(x, y) > 179.0] = -3024.0                             # outside the scan circle
    return hu.astype(np.int16)


def make_ct(path: Path) -> None:
    import SimpleITK as sitk

    rng = np.random.default_rng(0)
    n_z, n_y, n_x = SHAPE_ZYX
    x = (np.arange(n_x, dtype=np.float32) - n_x / 2) * SPACING_XYZ[0]
    y = (np.arange(n_y, dtype=np.float32) - n_y / 2) * SPACING_XYZ[1]
    X, Y = np.meshgrid(x, y)
    hu = np.empty(SHAPE_ZYX, np.int16)
    for k in range(n_z):
        hu[k] = _slice_hu(k, X, Y, rng)
    image = sitk.GetImageFromArray(hu)
    image.SetSpacing(SPACING_XYZ)
    image.SetOrigin((-179.2, -179.2, -600.0))
    sitk.WriteImage(image, str(path), useCompression=False)


CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from colonmatch.ctc import CTCSettings, extract_ctc
r = extract_ctc(sys.argv[1], sys.argv[2], settings=CTCSettings())
wall = time.perf_counter() - t0
peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
print(json.dumps({"wall_s": wall, "peak_rss_mb": peak_mb, "timings_s": r.timings_s,
                  "patches": len(r.patches), "lumen_ml": r.lumen_volume_ml, "triangles": r.n_triangles,
                  "area_cm2": r.area_mm2 / 100.0, "points_median": float(sorted(r.patches.n_points)[len(r.patches) // 2])}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=Path, help="keep the CT and the CTC folder here")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench_ctc_"))
    work.mkdir(parents=True, exist_ok=True)
    ct = work / "ct.nii"
    if not ct.exists():
        t = time.perf_counter()
        make_ct(ct)
        print(f"made {SHAPE_ZYX[::-1]} CT in {time.perf_counter() - t:.1f} s: {ct}")
    env = dict(os.environ, OMP_NUM_THREADS="2", OPENBLAS_NUM_THREADS="2", MKL_NUM_THREADS="2")
    out = work / "ctc"
    if out.exists():
        import shutil

        shutil.rmtree(out)
    proc = subprocess.run([sys.executable, "-c", CHILD, str(ct), str(out)], env=env, capture_output=True,
                          text=True, check=False)
    if proc.returncode:
        sys.exit(proc.stderr)
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"CTC 512x512x400 -> {r['patches']} patches: {r['wall_s']:.1f} s wall (imports included), "
          f"peak RSS {r['peak_rss_mb'] / 1024:.2f} GB   [issue 3: < 30 s, < 4 GB]")
    print("  steps: " + ", ".join(f"{k} {v:.1f} s" for k, v in r["timings_s"].items()))
    print(f"  lumen {r['lumen_ml']:.0f} ml, wall {r['area_cm2']:.0f} cm^2, {r['triangles']} triangles, "
          f"median {r['points_median']:.0f} points a patch")
    if not args.keep:
        import shutil

        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

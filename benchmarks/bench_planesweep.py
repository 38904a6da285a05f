"""Plane-sweep speed at the paper's configuration, beside OpenCV StereoBM in the same run.

Paper (Roth et al. 2014): upper field of 1920×540 video at half size = 960×270, up to 32
views, real time (15 fps) on a GPU. The rate counted here is view·plane·pixel cost
evaluations per second (one warped sample accumulated into the cost, the reference
counted as a view, as in eq. 1); StereoBM's is disparity·pixel evaluations per second.

    .venv/bin/python benchmarks/bench_planesweep.py [--planes 64] [--views 32] [--repeat 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from colonmatch.recon.planesweep import SweepSettings, plane_sweep, sweep_operands

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: tests.fixtures
from tests.fixtures.synthetic.scenes import plane_scene, sideways_poses  # noqa: E402


def stereobm_reference():
    """A function that times StereoBM on the Motorcycle pair: evaluations/s of ``repeat``
    computes. It is called between the sweep's runs, so that both see the same load of a
    shared machine (the ratio is what counts)."""
    from skimage import data

    left, right, _ = data.stereo_motorcycle()
    gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    bm = cv2.StereoBM.create(numDisparities=128, blockSize=15)
    bm.compute(gl, gr)

    def rate(repeat: int) -> float:
        t = time.perf_counter()
        for _ in range(repeat):
            bm.compute(gl, gr)
        return gl.size * 128 * repeat / (time.perf_counter() - t)
    return rate


def bench_stereobm(repeat: int) -> float:
    return stereobm_reference()(repeat)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planes", type=int, default=64)
    ap.add_argument("--views", type=int, default=32)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cost", default="both", choices=("both", "variance", "zncc"))
    args = ap.parse_args()
    w, h = 960, 270
    K = np.array([[480.0, 0, (w - 1) / 2], [0, 240.0, (h - 1) / 2], [0, 0, 1]])
    scene = plane_scene(seed=0, distance_mm=30.0, tilt_deg=20.0)
    T = sideways_poses(args.views, 0.25)
    images = [scene.render(K, Ti, (w, h)) for Ti in T]
    ref = args.views // 2
    others = [i for i in range(args.views) if i != ref]
    T_view_ref = np.stack([np.linalg.inv(T[i]) @ T[ref] for i in others])
    truth = scene.depth(K, T[ref], (w, h))
    n_eval = args.views * args.planes * w * h
    print(f"cv2 threads: {cv2.getNumThreads()}; {w}×{h}, {args.views} views, "
          f"{args.planes} planes = {n_eval:.3g} evaluations per depth map")
    costs = ("variance", "zncc") if args.cost == "both" else (args.cost,)
    stereobm = stereobm_reference()
    rates, bm_rates = [], []
    for cost in costs:
        settings = SweepSettings(n_views=args.views, n_planes=args.planes, cost=cost)
        kwargs = dict(settings=settings, depth_range=(15.0, 80.0))
        raw = [images[i] for i in others]
        dm = plane_sweep(images[ref], raw, K, T_view_ref, **kwargs)
        # As `reconstruct` runs it: each frame's operands made once, shared by every depth
        # map the frame is part of; their cost is printed per frame.
        t = time.perf_counter()
        ops = [sweep_operands(im, cost, settings.window) for im in images]
        dt_prep = (time.perf_counter() - t) / len(images)
        runs = {"from raw images": partial(plane_sweep, images[ref], raw, K, T_view_ref, **kwargs),
                "operands made once per frame": partial(
                    plane_sweep, images[ref], [ops[i] for i in others], K, T_view_ref,
                    ref_operands=ops[ref], **kwargs)}
        times = {name: [] for name in runs}
        ratios = []
        for _ in range(args.repeat):           # interleaved: all see the same machine load
            for name, run in runs.items():
                t = time.perf_counter()
                out = run()
                times[name].append(time.perf_counter() - t)
            bm_rates.append(stereobm(5))
            ratios.append(n_eval / times["operands made once per frame"][-1] / bm_rates[-1])
        err = np.abs(dm.depth - truth)
        ok = np.isfinite(err)
        same = np.array_equal(dm.depth, out.depth, equal_nan=True)
        print(f"plane sweep [{cost}] (valid {ok.mean():.0%}, median |Δz| {np.median(err[ok]):.3f} mm; "
              f"operands {dt_prep * 1e3:.1f} ms per frame; same depth both ways: {same})")
        for name, dts in times.items():
            med, best = float(np.median(dts)), min(dts)
            print(f"  {name:30s} median {med * 1e3:5.0f} ms/depth map = {1 / med:5.2f} fps, "
                  f"{n_eval / med:.3g} evaluations/s; best of {len(dts)} {best * 1e3:5.0f} ms = "
                  f"{n_eval / best:.3g}/s")
        rates.append((cost, n_eval / float(np.median(times["operands made once per frame"])),
                      float(np.median(ratios))))
    print(f"OpenCV StereoBM (Motorcycle 741×500, 128 disparities), between the sweep's runs: "
          f"median {np.median(bm_rates):.3g} evaluations/s")
    for cost, rate, ratio in rates:
        print(f"  plane sweep [{cost}] as reconstruct runs it, median: {ratio:.2f}x StereoBM "
              f"(run by run), {rate / 1e9:.2f}x the 1e9/s target")


if __name__ == "__main__":
    main()

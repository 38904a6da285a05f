"""Plane-sweep speed at the paper's configuration, beside OpenCV StereoBM in the same run.

Paper (Roth et al. 2014): upper field of 1920×540 video at half size = 960×270, up to 32
views, real time (15 fps) on a GPU. The rate counted here is view·plane·pixel cost
evaluations per second (one warped sample accumulated into the cost, the reference
counted as a view, as in eq. 1); StereoBM's is disparity·pixel evaluations per second.

    .venv/bin/python benchmarks/bench_planesweep.py [--planes 64] [--views 32] [--repeat 2]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from colonmatch.recon.planesweep import SweepSettings, plane_sweep, sweep_operands
from colonmatch.recon.synthetic import plane_scene, sideways_poses


def bench_stereobm(repeat: int) -> float:
    from skimage import data

    left, right, _ = data.stereo_motorcycle()
    gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    bm = cv2.StereoBM.create(numDisparities=128, blockSize=15)
    bm.compute(gl, gr)
    t = time.perf_counter()
    for _ in range(repeat):
        bm.compute(gl, gr)
    dt = (time.perf_counter() - t) / repeat
    return gl.size * 128 / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planes", type=int, default=64)
    ap.add_argument("--views", type=int, default=32)
    ap.add_argument("--repeat", type=int, default=2)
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
    for cost in costs:
        settings = SweepSettings(n_views=args.views, n_planes=args.planes, cost=cost)
        kwargs = dict(settings=settings, depth_range=(15.0, 80.0))
        plane_sweep(images[ref], [images[i] for i in others], K, T_view_ref, **kwargs)
        t = time.perf_counter()
        for _ in range(args.repeat):
            dm = plane_sweep(images[ref], [images[i] for i in others], K, T_view_ref, **kwargs)
        dt = (time.perf_counter() - t) / args.repeat
        err = np.abs(dm.depth - truth)
        ok = np.isfinite(err)
        print(f"plane sweep [{cost:8s}] {dt * 1e3:7.0f} ms/depth map = {1 / dt:5.2f} fps, "
              f"{n_eval / dt:.3g} evaluations/s  (valid {ok.mean():.0%}, "
              f"median |Δz| {np.median(err[ok]):.3f} mm)")
        # As `reconstruct` runs it: each frame's operands made once, shared by every depth
        # map the frame is part of; their cost is printed per frame.
        t = time.perf_counter()
        ops = [sweep_operands(im, cost, settings.window) for im in images]
        dt_prep = (time.perf_counter() - t) / len(images)
        t = time.perf_counter()
        for _ in range(args.repeat):
            dm2 = plane_sweep(images[ref], [ops[i] for i in others], K, T_view_ref,
                              ref_operands=ops[ref], **kwargs)
        dt2 = (time.perf_counter() - t) / args.repeat
        same = np.array_equal(dm.depth, dm2.depth, equal_nan=True)
        print(f"  operands made once per frame ({dt_prep * 1e3:.1f} ms each): {dt2 * 1e3:7.0f} ms/depth "
              f"map = {1 / dt2:5.2f} fps, {n_eval / dt2:.3g} evaluations/s, "
              f"{dt / dt2:.2f}x the above, same depth: {same}")
    rate_bm = bench_stereobm(max(5, args.repeat * 5))
    print(f"OpenCV StereoBM (Motorcycle 741×500, 128 disparities): {rate_bm:.3g} evaluations/s")


if __name__ == "__main__":
    main()

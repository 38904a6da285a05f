"""Speed of rigid CPD over all 370 patches, against the exhaustive run and pycpd 2.0.0.

One OC-like cloud (~2000 points) of a phantom polyp against its CTC patches. Prints:
the time of ``cpd`` (multi-start, coarse-to-fine, pruned) over all patches; the exhaustive
run (every patch refined) and whether the winner and its sigma are equal; pycpd from the
same starts on a subset of patches, its time per patch, the speed-up of our CPD from the
same start, and whether the two rank the subset alike.

    python benchmarks/bench_cpd_speed.py [--work DIR] [--subset 6] [--synthetic]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def load_case(args):
    """(patches, surface, wall, polyp patch index, center, normal)."""
    if args.synthetic:
        from tests.fixtures.synthetic.colon import extract_patches, synthetic_colon

        col = synthetic_colon(0, n_polyps=3)
        ps = extract_patches(col, radius_mm=args.radius)
        return ps, col.mesh, col.mesh, 0, col.polyp_centers[0], col.polyp_normals[0]
    from bench_matching_accuracy import phantom_cases

    _, ps, colon, wall, polyps = next(phantom_cases(args.work, args.radius, 1, 1))
    pidx, center, normal, _ = polyps[0]
    return ps, colon, wall, pidx, center, normal


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=Path("bench_acc/work"))
    ap.add_argument("--radius", type=float, default=17.0)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--subset", type=int, default=6, help="patches for the pycpd comparison")
    ap.add_argument("--synthetic", action="store_true")
    args = ap.parse_args()

    from threadpoolctl import threadpool_limits

    from colonmatch.registration.cpd import cpd_rigid
    from colonmatch.registration.init import viewing_direction
    from colonmatch.registration.problem import Problem
    from colonmatch.registration.pycpd_ref import pycpd_rigid
    from colonmatch.registration.settings import ScoreSettings
    from colonmatch.scoring import score
    from tests.fixtures.synthetic.colon import cut_oc_view

    ps, colon, wall, pidx, center, normal = load_case(args)
    view = cut_oc_view(wall, center, normal, seed=7, radius_mm=ps.radius_mm,
                       n_points=args.points, geodesic=not args.synthetic)
    print(f"{len(ps)} patches of radius {ps.radius_mm:g} mm, {np.diff(ps.offsets).mean():.0f} "
          f"points each on average; cloud {len(view.points)} points; {os.cpu_count()} cores; "
          f"load average {os.getloadavg()[0]:.1f}")

    # The method as shipped: multi-start, coarse-to-fine, pruned, 2 workers.
    s = ScoreSettings(progress=False)
    c0, t0 = time.process_time(), time.perf_counter()
    fast = score(view.points, ps, methods=("cpd",), normals=view.normals, settings=s)["cpd"]
    t_fast, c_fast = time.perf_counter() - t0, time.process_time() - c0
    # Exhaustive: every patch refined (same starts, same stages, no pruning).
    ex_s = dataclasses.replace(s, search=dataclasses.replace(s.search, prune=False))
    t0 = time.perf_counter()
    ex = score(view.points, ps, methods=("cpd",), normals=view.normals, settings=ex_s)["cpd"]
    t_ex = time.perf_counter() - t0
    wf, we = int(np.argmin(fast.sigma)), int(np.argmin(ex.sigma))
    print(f"cpd, all {len(ps)} patches, 16 starts: {t_fast:.1f} s wall ({c_fast:.1f} s CPU), "
          f"target < 20 s")
    print(f"exhaustive (every patch refined): {t_ex:.1f} s; winner {wf} vs {we} "
          f"({'equal' if wf == we else 'DIFFERENT'}), sigma {fast.sigma[wf]:.6f} vs "
          f"{ex.sigma[we]:.6f} mm (rel diff {abs(fast.sigma[wf] / ex.sigma[we] - 1):.1e}); "
          f"true polyp patch rank {fast.rank[pidx]} vs {ex.rank[pidx]}")

    # pycpd on a subset, from the same start our refinement carries on (best coarse start).
    problem = Problem(view.points, viewing_direction(view.points, view.normals), ps, None, s)
    coarse = problem.coarse.results
    rng = np.random.default_rng(0)
    subset = list(dict.fromkeys([pidx, wf, *np.flatnonzero(ps.polyp_ids >= 0).tolist(),
                                 *rng.choice(len(ps), args.subset, replace=False).tolist()]))
    subset = subset[: args.subset]
    t_ref, t_ours, s_ref, s_ours = [], [], [], []
    with threadpool_limits(1, "blas"):
        for i in subset:
            X = ps.points(i).astype(float)
            T0 = problem.starts[i][coarse[i].start[0]]
            t = time.perf_counter()
            _, sr, _ = pycpd_rigid(X, view.points, T_init=T0, tolerance=1e-8, max_iterations=150)
            t_ref.append(time.perf_counter() - t)
            t = time.perf_counter()
            _, so, _ = cpd_rigid(X, view.points, T_init=T0)
            t_ours.append(time.perf_counter() - t)
            s_ref.append(sr[0])
            s_ours.append(so[0])
    s_ref, s_ours = np.array(s_ref), np.array(s_ours)
    agree = bool((np.argsort(s_ref) == np.argsort(s_ours)).all())
    per = np.sum(t_ref) / len(subset)
    print(f"pycpd, {len(subset)} patches from the same start, one thread: {per:.2f} s per patch "
          f"(x 370 patches x 16 starts = {per * 370 * 16 / 60:.0f} min; one start "
          f"{per * 370 / 60:.1f} min); our float32 CPD same start "
          f"{np.sum(t_ours) / len(subset):.3f} s per patch: speed-up "
          f"{np.sum(t_ref) / np.sum(t_ours):.1f}x; whole search vs pycpd one start "
          f"{per * 370 / t_fast:.0f}x")
    print(f"sigma ours vs pycpd (subset): max rel diff {np.max(np.abs(s_ours / s_ref - 1)):.1e}; "
          f"rankings {'agree' if agree else 'DIFFER'}")


if __name__ == "__main__":
    main()

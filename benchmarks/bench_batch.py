"""Batch throughput on a real Dask cluster: cases per minute with 1 and 2 `dask worker`s.

    python benchmarks/bench_batch.py --n 3 --out bench_batch_out [--size 320x90 --frames 12]
                                     [--patches 20] [--workers 1 2]

Makes (or reuses) ``n`` small random phantoms, then for each worker count starts a
`dask scheduler` and that many single-threaded `dask worker` processes on 127.0.0.1 (as
tests/test_batch_distributed.py does, whose ``Cluster`` it uses), runs the batch against the
scheduler from scratch (``--method cpd --poses gt``) and prints its wall time, cases per
minute and the speed-up over the first worker count. The workers share this machine's cores,
so the speed-up says how well the cases run side by side here, not what a cluster gives.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: tests.fixtures

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    from colonmatch.ctc import CTCSettings
    from colonmatch.phantom import make_phantom
    from colonmatch.run import RunSettings
    from colonmatch.run.batch import run_batch
    from tests.fixtures.local_cluster import Cluster

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("bench_batch_out"))
    ap.add_argument("--size", default="320x90")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--patches", type=int, default=20, help="CTC patches per case (paper: 370)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()

    w, h = (int(v) for v in args.size.split("x"))
    cases = []
    for s in range(args.n):
        case = args.out / "cases_in" / f"random_{s:03d}"
        if not (case / "truth.json").is_file():
            make_phantom(case, seed=s, preset="random", width=w, height=h, n_frames=args.frames,
                         spacing_mm=(1.4, 1.4, 2.0), overwrite=True, progress=False)
        cases.append(case.resolve())
    settings = RunSettings(ctc=CTCSettings(n_patches=args.patches))

    print(f"\n{args.n} cases {args.size}, {args.frames} frames, {args.patches} patches, cpd, gt poses")
    print("| workers | wall (s) | cases / min | speed-up |\n|---|---|---|---|")
    first = None
    for n_workers in args.workers:
        batch = args.out / f"batch_{n_workers}w"
        shutil.rmtree(batch, ignore_errors=True)
        cluster = Cluster(args.out / f"cluster_{n_workers}w", n_workers)
        try:
            t = time.perf_counter()
            r = run_batch(cases, batch, methods=("cpd",), scheduler=cluster.address,
                          progress=False, settings=settings)
            wall = time.perf_counter() - t
        finally:
            cluster.stop()
        if r.n_failed:
            raise SystemExit(f"{r.n_failed} cases failed: {r.failures}")
        first = first or wall
        print(f"| {n_workers} | {wall:.1f} | {60 * args.n / wall:.2f} | {first / wall:.2f} |",
              flush=True)


if __name__ == "__main__":
    main()

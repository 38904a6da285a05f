"""Patches on worker threads: numpy and Open3D release the GIL in their kernels."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from colonmatch.registration.settings import ScoreSettings


def parallel_map(fn: Callable, items: Sequence, *, settings: ScoreSettings,
                 desc: str) -> tuple[list, np.ndarray]:
    """``[fn(x) for x in items]`` on ``settings.workers`` threads under a progress bar.

    Returns:
        The values in the order of ``items``, and each one's wall time in seconds (len,).
    """
    from threadpoolctl import threadpool_limits
    from tqdm import tqdm

    def timed(x):
        t = time.perf_counter()
        value = fn(x)
        return value, time.perf_counter() - t

    bar = tqdm(total=len(items), desc=desc, disable=not settings.progress, leave=False)
    # One BLAS thread per worker: OpenBLAS's own threads on top of ours oversubscribe the
    # cores (a 4-wide GEMM ran 10x slower with them).
    limit = threadpool_limits(1, "blas") if settings.workers > 1 else None
    try:
        if settings.workers <= 1:
            out = []
            for x in items:
                out.append(timed(x))
                bar.update()
        else:
            with ThreadPoolExecutor(settings.workers) as pool:
                futures = [pool.submit(timed, x) for x in items]
                for f in futures:
                    f.add_done_callback(lambda _: bar.update())
                out = [f.result() for f in futures]
    finally:
        bar.close()
        if limit is not None:
            limit.restore_original_limits()
    return [v for v, _ in out], np.array([t for _, t in out], float)

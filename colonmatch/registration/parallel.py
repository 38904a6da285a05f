"""Patches on worker threads (numpy releases the GIL in its kernels), or in batches on this
thread (Open3D's closest-point query holds the GIL but spreads one call over the cores)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait

import numpy as np

from colonmatch.registration.settings import ScoreSettings


def parallel_map(fn: Callable, items: Sequence, *, settings: ScoreSettings,
                 desc: str) -> tuple[list, np.ndarray]:
    """``[fn(x) for x in items]`` on ``settings.workers`` threads under a progress bar.

    Returns:
        The values in the order of ``items``, and each one's wall time in seconds (len,).
    """
    from tqdm import tqdm

    from colonmatch.threads import one_blas_thread, threads_or_cores

    def timed(x):
        t = time.perf_counter()
        value = fn(x)
        return value, time.perf_counter() - t

    # One BLAS thread, with one worker too: OpenBLAS's own threads on top of ours
    # oversubscribe the cores (a 4-wide GEMM ran 10x slower with them), and its threaded
    # kernels sum in another order (colonmatch.threads).
    with tqdm(total=len(items), desc=desc, disable=not settings.progress, leave=False) as bar, \
            one_blas_thread():
        workers = threads_or_cores(settings.workers)
        if workers <= 1:
            out = []
            for x in items:
                out.append(timed(x))
                bar.update()
        else:
            out = _on_threads(timed, items, workers, bar)
    return [v for v, _ in out], np.array([t for _, t in out], float)


def batched_map(fn: Callable, items: Sequence, *, settings: ScoreSettings, desc: str,
                batch: int) -> tuple[list, np.ndarray]:
    """``fn(chunk)`` over ``items`` in chunks of ``batch``, on this thread, under a progress
    bar; ``fn`` returns one value per item of its chunk. A signal lands between chunks.

    Returns:
        The values in the order of ``items``, and each one's share of its chunk's wall time
        in seconds (len,).
    """
    from tqdm import tqdm

    from colonmatch.threads import one_blas_thread

    items = list(items)
    values, times = [], []
    with tqdm(total=len(items), desc=desc, disable=not settings.progress, leave=False) as bar, \
            one_blas_thread():
        for a in range(0, len(items), batch):
            chunk = items[a:a + batch]
            t = time.perf_counter()
            out = list(fn(chunk))
            if len(out) != len(chunk):
                raise ValueError(f"{desc}: {len(out)} values for {len(chunk)} items")
            values += out
            times += [(time.perf_counter() - t) / len(chunk)] * len(chunk)
            bar.update(len(chunk))
    return values, np.array(times, float)


def _on_threads(timed: Callable, items: Sequence, workers: int, bar) -> list:
    """The values of ``timed`` over ``items`` on ``workers`` threads, in order.

    An error in one item, or a signal (Ctrl-C, SIGTERM: the CLI raises it in this, the main
    thread), cancels the items not started and returns at once; the threads finish only the
    item each has in hand. The short waits are what let the signal in promptly.
    """
    pool = ThreadPoolExecutor(workers)
    try:
        futures = [pool.submit(timed, x) for x in items]
        for f in futures:
            f.add_done_callback(lambda _: bar.update())
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.25, return_when=FIRST_EXCEPTION)
            failed = [f for f in futures if f in done and f.exception() is not None]
            if failed:
                failed[0].result()          # the first failed item's error
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    return [f.result() for f in futures]

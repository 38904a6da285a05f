"""Threads that cannot change a result: the same inputs give the same bytes on any machine.

Two libraries sum in an order that depends on their thread count or on scheduling, and
the methods downstream amplify a last-bit difference:

- OpenBLAS's threaded kernels sum in another order than its one-thread ones. The tracker's
  bundle adjustment turned that into poses 1e-6 apart between one core and two, and the
  whole reconstruction followed. Every stage runs with one BLAS thread: the matrices are
  small, the parallelism is ours (threads over patches or planes).
- Open3D's ICP merges its per-thread correspondence lists in the order the threads finish:
  point-to-plane and GICP gave different sigma in 41 of 370 patches from one run to the
  next, and a chaotic fit turned that into the true polyp's rank 1 or 165. The ICP
  baselines run Open3D on one thread each (over patches on our worker threads).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


def machine_cores() -> int:
    """The cores this process may run on (a cluster job's share, not the whole node)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:          # not Linux
        return os.cpu_count() or 1


def threads_or_cores(threads: int | None) -> int:
    """A thread count as set, or the machine's cores for ``None`` (the default setting)."""
    return machine_cores() if threads is None else int(threads)


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS on one thread inside the block (threadpoolctl); restored after."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1, "blas"):
        yield


@contextlib.contextmanager
def open3d_one_thread() -> Iterator[None]:
    """Open3D's own parallelism (oneTBB) off inside the block; the limit before is restored.
    Process-wide: only for stages whose calls run one at a time per worker thread."""
    import open3d as o3d

    before = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(before)

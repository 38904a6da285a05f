"""The plane sweep's entry point: its settings, the thread driver over the planes, and
:func:`plane_sweep`, which turns the minima into a depth map and rejects what is unsure."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import cv2
import numpy as np

from colonmatch.errors import InputError
from colonmatch.recon.planesweep.costs import PlaneCost
from colonmatch.recon.planesweep.geometry import inverse_depth_planes
from colonmatch.recon.planesweep.minima import MinTracker, SweepMinima, select_depth
from colonmatch.recon.planesweep.operands import (
    COSTS,
    CostName,
    Operands,
    local_std,
    sweep_operands,
)
from colonmatch.threads import threads_or_cores


@dataclasses.dataclass(frozen=True)
class SweepSettings:
    """Plane-sweep settings; defaults follow the paper where it gives values.

    Attributes:
        n_views: views per reference, the reference included (paper: up to 32).
        n_planes: planes, uniform in inverse depth.
        depth_range: (near, far) in the poses' units; None = estimated by the pipeline.
        cost: ``"variance"`` (paper, eq. 1–2) or ``"zncc"`` (robust to lighting changes).
        window: side of the box window of the aggregation (pixels, odd); None = 7 for
            ``variance``, 11 for ``zncc`` (whose normalisation needs more samples).
        max_ratio: ``variance``: reject pixels whose best cost exceeds this fraction of the
            cost at the best other local minimum over the planes (ambiguous matches); the
            variance has no fixed scale, so the test is a ratio.
        min_margin: ``zncc``: reject pixels whose best other local minimum is less than this
            above the best (the cost is 1 − NCC, on a fixed scale, so the test is a margin).
        min_texture: reject pixels whose local standard deviation (gray levels, in the
            window) is below this (textureless).
        min_view_fraction: reject pixels seen by fewer than this fraction of the views.
        threads: planes swept in parallel runs (see :func:`sweep`); None: the machine's
            cores. The depths are the same bytes whatever the number.
    """

    n_views: int = 32
    n_planes: int = 64
    depth_range: tuple[float, float] | None = None
    cost: CostName = "variance"
    window: int | None = None
    max_ratio: float = 0.8
    min_margin: float = 0.02
    min_texture: float = 2.0
    min_view_fraction: float = 0.5
    threads: int | None = None

    def __post_init__(self) -> None:
        if self.cost not in COSTS:
            raise InputError("--cost", f"unknown cost {self.cost!r}; valid: {', '.join(COSTS)}")
        if self.n_views < 2:
            raise InputError("--views", f"needs at least 2 views, got {self.n_views}")
        if self.n_planes < 3:
            raise InputError("--planes", f"needs at least 3 planes, got {self.n_planes}")
        if self.window is None:
            object.__setattr__(self, "window", 11 if self.cost == "zncc" else 7)
        if self.window < 1 or self.window % 2 == 0:
            raise InputError("window", f"must be a positive odd number, got {self.window}")
        if self.depth_range is not None:
            near, far = self.depth_range
            if not (0 < near < far < np.inf):
                raise InputError("--depth-range", f"needs 0 < MIN < MAX, got {near:g} {far:g}")


@dataclasses.dataclass(frozen=True)
class DepthMap:
    """One reference frame's sweep result.

    Attributes:
        depth: (H, W) float32 z-depth, NaN where rejected.
        confidence: (H, W) float32 in [0, 1]: 1 − best/second-best cost (variance) or
            the margin second − best (zncc); 0 where rejected.
        cost: (H, W) float32 aggregated cost at the chosen plane.
    """

    depth: np.ndarray
    confidence: np.ndarray
    cost: np.ndarray


def sweep(ref: np.ndarray | Operands, views: Sequence[np.ndarray | Operands], K: np.ndarray,
          T_view_ref: np.ndarray, depths: np.ndarray, *, cost: CostName = "variance",
          window: int = 7, callback=None, threads: int = 2) -> SweepMinima:
    """Sweep the planes and keep, per pixel, what the depth selection needs.

    Args:
        ref: (H, W) reference image, gray levels, or its :func:`sweep_operands`.
        views: V images (H, W) of the other views, or their operands (a pipeline that
            sweeps many depth maps prepares each frame once).
        K: (3, 3) intrinsics shared by all images.
        T_view_ref: (V, 4, 4) reference-camera to view-camera transforms.
        depths: (P,) plane depths.
        callback: ``callback(p, cost)`` with each plane's (H, W) aggregated cost, in plane
            order (the sweep then runs on one thread).
        threads: the planes are split into this many runs of neighbouring planes, swept on
            as many threads with OpenCV's own threading off, and their minima merged. One
            thread per core beats OpenCV's per-call threading, which leaves the numpy steps
            between its calls on one core (2 cores: 1.5x).
    """
    def operands(img):
        return img if isinstance(img, Operands) else sweep_operands(img, cost, window)
    plane_cost = PlaneCost(operands(ref), [operands(v) for v in views], K, T_view_ref, depths,
                           cost=cost, window=window)
    n = len(depths)
    runs = 1 if callback is not None or n < 8 else max(1, min(int(threads), n // 4))
    if runs == 1:
        return _sweep_run(plane_cost, 0, n, callback).result()
    from concurrent.futures import ThreadPoolExecutor

    edges = np.linspace(0, n, runs + 1).round().astype(int)
    previous = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with ThreadPoolExecutor(runs) as pool:
            trackers = list(pool.map(lambda r: _sweep_run(plane_cost.copy(), int(edges[r]),
                                                          int(edges[r + 1]), None), range(runs)))
    finally:
        cv2.setNumThreads(previous)
    merged = trackers[0]
    for t in trackers[1:]:
        merged.merge(t)
    return merged.result()


def _sweep_run(plane_cost: PlaneCost, start: int, stop: int, callback) -> MinTracker:
    """Local minima among planes start..stop-1 (their neighbours' costs are computed too)."""
    n = len(plane_cost.depths)
    h, w = plane_cost.shape
    tracker = MinTracker((h, w))
    first, last = max(start - 1, 0), min(stop, n - 1)
    # Rolling cost planes (k − 1, k, k + 1) and view counts.
    c_prev, c_mid, c_next = (np.empty((h, w), np.float32) for _ in range(3))
    n_prev, n_mid, n_next = (np.empty((h, w), np.uint8) for _ in range(3))
    is_min, below_right = np.empty((h, w), np.uint8), np.empty((h, w), np.uint8)
    plane_cost(first, c_mid, n_mid)
    if callback is not None:
        callback(first, c_mid)
    for k in range(first, last + 1):
        if k + 1 <= last:
            plane_cost(k + 1, c_next, n_next)
            if callback is not None:
                callback(k + 1, c_next)
        if start <= k < stop:
            # Plane k is a local minimum where it is below both neighbours (the ends of the
            # range have one).
            left = c_prev if k > 0 else c_mid
            right = c_next if k < n - 1 else c_mid
            if k == 0:
                cv2.compare(c_mid, right, cv2.CMP_LE, dst=is_min)
            elif k == n - 1:
                cv2.compare(c_mid, left, cv2.CMP_LT, dst=is_min)
            else:
                cv2.compare(c_mid, left, cv2.CMP_LT, dst=is_min)
                cv2.compare(c_mid, right, cv2.CMP_LE, dst=below_right)
                cv2.bitwise_and(is_min, below_right, dst=is_min)
            tracker.offer(k, left, c_mid, right, n_mid, is_min)
        c_prev, c_mid, c_next = c_mid, c_next, c_prev
        n_prev, n_mid, n_next = n_mid, n_next, n_prev
    return tracker


def plane_sweep(ref: np.ndarray, views: Sequence[np.ndarray | Operands], K: np.ndarray,
                T_view_ref: np.ndarray, *, settings: SweepSettings = SweepSettings(),
                depth_range: tuple[float, float] | None = None,
                ref_mask: np.ndarray | None = None, callback=None,
                ref_operands: Operands | None = None) -> DepthMap:
    """Depth map of ``ref`` from ``views`` (see :mod:`colonmatch.recon.planesweep`).

    Args:
        ref: (H, W) reference image (uint8 or float gray levels).
        views: V ≤ n_views − 1 images of the same size, or their :func:`sweep_operands`
            for ``settings`` (made once per frame when many depth maps share the frames).
        ref_operands: the reference's operands, if already made.
        K: (3, 3) pinhole intrinsics.
        T_view_ref: (V, 4, 4) reference-camera to view-camera transforms.
        depth_range: (near, far); overrides ``settings.depth_range``.
        ref_mask: (H, W) bool, True where the reference must not get a depth (highlights).
        callback: ``callback(p, cost)`` with each plane's aggregated cost (for viewers).
    """
    rng = depth_range if depth_range is not None else settings.depth_range
    if rng is None:
        raise InputError("depth-range", "no depth range given and none estimated")
    if len(views) == 0:
        raise InputError("views", "the plane sweep needs at least one view besides the reference")
    T_view_ref = np.asarray(T_view_ref, dtype=np.float64).reshape(-1, 4, 4)
    depths = inverse_depth_planes(rng[0], rng[1], settings.n_planes)
    minima = sweep(ref if ref_operands is None else ref_operands, views, K, T_view_ref,
                   depths, cost=settings.cost,
                   window=settings.window, callback=callback,
                   threads=threads_or_cores(settings.threads))
    depth, ratio, interior = select_depth(minima, depths)
    if settings.cost == "zncc":
        margin = np.where(np.isfinite(minima.c_second), minima.c_second - minima.c_best, 2.0)
        unambiguous = margin >= settings.min_margin
        confidence = np.clip(margin, 0.0, 1.0).astype(np.float32)
    else:
        unambiguous = ratio <= settings.max_ratio
        confidence = np.clip(1.0 - ratio, 0.0, 1.0).astype(np.float32)
    keep = interior & unambiguous
    keep &= local_std(ref, settings.window) >= settings.min_texture
    if ref_mask is not None:
        keep &= ~ref_mask
    keep &= minima.n_views >= settings.min_view_fraction * (len(views) + 1)
    depth = np.where(keep, depth, np.nan).astype(np.float32)
    return DepthMap(depth=depth, confidence=np.where(keep, confidence, 0.0).astype(np.float32),
                    cost=minima.c_best.astype(np.float32))

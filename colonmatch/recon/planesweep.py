"""Multi-view plane sweep (Collins 1996; Yang & Pollefeys 2005), the paper's dense-depth step.

Fronto-parallel planes ``z = d`` in the reference camera are swept, uniformly in inverse
depth. For each plane every view is warped into the reference by the plane-induced
homography and a per-pixel dissimilarity across the views is accumulated:

* ``"variance"`` — the paper's cost (Roth et al. 2014, eq. 1–2):
  ζ = (1/N_V) Σ_i I_iᵀI_i − sᵀs with s = (1/N_V) Σ_i I_i, the variance across views.
* ``"zncc"`` — 1 − mean zero-mean normalised cross-correlation between the reference and
  each view. Every image is normalised once by its local mean and deviation (the window
  of the aggregation) before warping, so that ZNCC costs one warp and one accumulate per
  view and plane, like the variance; it ignores the smooth gain and offset changes of a
  light that moves with the scope.

The cost is aggregated over a box window, the depth is the argmin over planes refined by a
parabola through the neighbouring planes, and each pixel gets a confidence from the ratio
of the best cost to the best cost away from it. Pixels that are ambiguous, textureless,
specular, seen by too few views or at the ends of the range are NaN.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from typing import Literal

import cv2
import numpy as np

from colonmatch.errors import InputError

CostName = Literal["variance", "zncc"]
COSTS: tuple[str, ...] = ("variance", "zncc")
_WARP_FLAGS = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP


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
        threads: planes swept in parallel runs (see :func:`sweep`).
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
    threads: int = 2

    def __post_init__(self) -> None:
        if self.cost not in COSTS:
            raise InputError("cost", f"unknown cost {self.cost!r}; valid: {', '.join(COSTS)}")
        if self.n_views < 2:
            raise InputError("views", f"needs at least 2 views, got {self.n_views}")
        if self.n_planes < 3:
            raise InputError("planes", f"needs at least 3 planes, got {self.n_planes}")
        if self.window is None:
            object.__setattr__(self, "window", 11 if self.cost == "zncc" else 7)
        if self.window < 1 or self.window % 2 == 0:
            raise InputError("window", f"must be a positive odd number, got {self.window}")
        if self.depth_range is not None:
            near, far = self.depth_range
            if not (0 < near < far and np.isfinite(far)):
                raise InputError("depth-range", f"needs 0 < MIN < MAX, got {near:g} {far:g}")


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


def inverse_depth_planes(near: float, far: float, n: int) -> np.ndarray:
    """(n,) plane depths from near to far, uniform in 1/d."""
    return 1.0 / np.linspace(1.0 / near, 1.0 / far, n)


def plane_homography(K_ref: np.ndarray, K_view: np.ndarray, T_view_ref: np.ndarray,
                     depth: float) -> np.ndarray:
    """Homography taking reference pixels to view pixels through the plane z_ref = depth.

    A point on the plane nᵀX = d (n = e_z) maps as X_view = R X + t = (R + t nᵀ/d) X, so
    H = K_view (R + t nᵀ/d) K_ref⁻¹ (the issue's R − t nᵀ/d is the nᵀX + d = 0 convention).
    """
    R, t = T_view_ref[:3, :3], T_view_ref[:3, 3]
    n = np.array([0.0, 0.0, 1.0])
    return K_view @ (R + np.outer(t, n) / depth) @ np.linalg.inv(K_ref)


def normalise_local(image: np.ndarray, window: int, eps: float) -> np.ndarray:
    """(I − μ) / sqrt(σ² + eps) with μ, σ² over a box window: the per-pixel ZNCC operand."""
    img = image.astype(np.float32)
    mu = cv2.blur(img, (window, window), borderType=cv2.BORDER_REFLECT)
    var = cv2.blur(img * img, (window, window), borderType=cv2.BORDER_REFLECT) - mu * mu
    return (img - mu) / np.sqrt(np.maximum(var, 0.0) + eps)


# The ZNCC operand Î (zero mean, unit variance) as uint8: Î · ZNCC_SCALE + ZNCC_ZERO, which
# clips beyond ±4 σ and rounds to 1/32 σ. The rounding adds a variance of 1/(12·32²) ≈ 8e-5
# to a unit-variance signal: a ZNCC changes by about that, far below the margins used.
ZNCC_SCALE = 32.0
ZNCC_ZERO = 128


def quantise_zncc(normalised: np.ndarray) -> np.ndarray:
    q = np.rint(normalised * ZNCC_SCALE + ZNCC_ZERO)
    return np.clip(q, 0, 255).astype(np.uint8)


@dataclasses.dataclass(frozen=True)
class Operands:
    """One image as the sweep's cost reads it: ``as_ref`` when it is the reference (float32),
    ``as_view`` when it is warped (uint8 where it can be). Made once per frame by
    :func:`sweep_operands`, they serve every depth map that frame is part of."""

    as_ref: np.ndarray
    as_view: np.ndarray


_ZNCC_EPS = 4.0     # gray levels²: keeps flat regions' normalisation finite


def sweep_operands(image: np.ndarray, cost: CostName, window: int) -> Operands:
    """The cost's operands of one image (ZNCC: normalised by its local mean and deviation)."""
    if cost == "zncc":
        normalised = normalise_local(image, window, _ZNCC_EPS)
        return Operands(normalised, quantise_zncc(normalised))
    view = np.asarray(image)
    return Operands(np.asarray(image, np.float32),
                    view if view.dtype == np.uint8 else view.astype(np.float32))


def local_std(image: np.ndarray, window: int) -> np.ndarray:
    img = image.astype(np.float32)
    mu = cv2.blur(img, (window, window), borderType=cv2.BORDER_REFLECT)
    var = cv2.blur(img * img, (window, window), borderType=cv2.BORDER_REFLECT) - mu * mu
    return np.sqrt(np.maximum(var, 0.0))


def _view_quads(H_invs: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Each view's image (one pixel in from the edge) in reference pixels: (..., 4, 2) and
    (...,) bool, False where the quad wraps behind the reference camera (H_invs: (..., 3, 3))."""
    corners = np.array([[1, 1, 1], [w - 2, 1, 1], [w - 2, h - 2, 1], [1, h - 2, 1]], float)
    p = np.einsum("...ij,cj->...ci", H_invs, corners)
    ok = (p[..., 2] > 1e-9).all(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        quads = np.clip(p[..., :2] / p[..., 2:], -1e5, 1e5)
    return np.nan_to_num(quads), ok


def footprint_spans(quads: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Each convex (V, 4, 2) quad's pixel centres per row: (V, H) first and last column,
    an empty row as (w, w − 1). From the four edges' half-planes."""
    p = np.asarray(quads, float)
    e = np.roll(p, -1, axis=1) - p                                       # (V, 4, 2)
    area = np.sum(p[..., 0] * np.roll(p[..., 1], -1, 1) - np.roll(p[..., 0], -1, 1) * p[..., 1], 1)
    sgn = np.where(area >= 0, 1.0, -1.0)[:, None, None]
    y = np.arange(h, dtype=float)[None, None, :]
    # Inside: sgn · (e_x (y − p_y) − e_y (x − p_x)) >= 0, i.e. a·x + b >= 0 per edge and row.
    a = np.broadcast_to(-sgn * e[..., 1:2], (len(p), 4, h))
    b = sgn * (e[..., 0:1] * (y - p[..., 1:2]) + e[..., 1:2] * p[..., 0:1])
    with np.errstate(divide="ignore", invalid="ignore"):
        x = -b / a
    lo = np.max(np.where(a > 0, np.ceil(x - 1e-9), -np.inf), axis=1)          # (V, H)
    hi = np.min(np.where(a < 0, np.floor(x + 1e-9), np.inf), axis=1)
    empty = np.any((a == 0) & (b < 0), axis=1)
    lo = np.clip(lo, 0, w).astype(np.int64)
    hi = np.clip(hi, -1, w - 1).astype(np.int64)
    ok = ~empty & (lo <= hi)
    return np.where(ok, lo, w), np.where(ok, hi, w - 1)


def _runs_image(at: np.ndarray, values: np.ndarray, w: int) -> np.ndarray:
    """(H, W) uint8 from per-row step positions (H, K), sorted, and the (H, K + 1) values
    before, between and after them."""
    h = len(at)
    runs = np.diff(np.concatenate([np.zeros((h, 1), np.int64), at, np.full((h, 1), w)], 1), axis=1)
    return np.repeat(values.ravel(), runs.ravel()).reshape(h, w)


def coverage_count(lo: np.ndarray, hi: np.ndarray, w: int) -> np.ndarray:
    """(..., H, W) uint8: how many of the (..., V, H) row spans of :func:`footprint_spans`
    hold each pixel centre (the leading axes: planes, say).

    On a row the count is a step function, up at each span's start and down after its end:
    the steps, sorted per row, give its values and run lengths, and one ``np.repeat``
    writes every image (4x faster than a difference image and its running sum).
    """
    *lead, n_views, h = lo.shape
    if n_views == 0:
        return np.zeros((*lead, h, w), np.uint8)
    at = np.swapaxes(np.concatenate([lo, hi + 1], axis=-2), -1, -2).reshape(-1, 2 * n_views)
    step = np.broadcast_to(np.repeat(np.array([1, -1], np.int16), n_views), at.shape)
    order = np.argsort(at, axis=1, kind="stable")
    at, step = np.take_along_axis(at, order, 1), np.take_along_axis(step, order, 1)
    values = np.zeros((len(at), at.shape[1] + 1), np.uint8)
    values[:, 1:] = np.cumsum(step, axis=1)
    return _runs_image(at, values, w).reshape(*lead, h, w)


class _DerotatedView:
    """One view resampled once so that every plane's warp is affine, not projective.

    With c = A⁻¹ K t (A = K R K⁻¹), a reference pixel x on the plane z = 1/q lands where the
    view, resampled as Y(y) = view(A (y, 1)), holds y = (x + c_xy q) / (1 + c_z q): a scale
    and a shift per plane. OpenCV's affine warp is 3-5x faster than its perspective one;
    the resampling is done once per view, bicubic, so that the second interpolation costs
    little sharpness. (Resampling at 2x to spare even that made the affine warps read 4x the
    memory and the sweep slower than the perspective warps it replaces.)
    """

    def __init__(self, canvas: np.ndarray, c: np.ndarray, origin: np.ndarray,
                 q: np.ndarray, size: tuple[int, int], zero: float):
        s = 1.0 / (1.0 + c[2] * q)                                      # (P,)
        self.M = np.zeros((len(q), 2, 3))
        self.M[:, 0, 0] = self.M[:, 1, 1] = s
        self.M[:, :, 2] = s[:, None] * c[None, :2] * q[:, None] - origin[None]
        self.canvas, self.size, self.zero = canvas, size, zero

    def warp(self, p: int, dst: np.ndarray) -> None:
        cv2.warpAffine(self.canvas, self.M[p], self.size, dst=dst, flags=_WARP_FLAGS,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=self.zero)


# The resampled view may reach this far beyond the image (in image sizes) before the sweep
# falls back to the projective warp for it.
_MAX_CANVAS = 3.0


def derotate_view(img: np.ndarray, A: np.ndarray, b: np.ndarray, q: np.ndarray,
                  size: tuple[int, int], zero: float) -> _DerotatedView | None:
    """The affine form of one view's plane warps (see :class:`_DerotatedView`), or None
    where it does not apply (a plane through or behind the view's camera, a huge canvas)."""
    w, h = size
    c = np.linalg.solve(A, b)
    if np.any(1.0 + c[2] * q <= 1e-3):
        return None
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    qq = np.array([q.min(), q.max()])
    y = (corners[None] + c[None, None, :2] * qq[:, None, None]) / (1.0 + c[2] * qq)[:, None, None]
    lo, hi = np.floor(y.reshape(-1, 2).min(0)) - 2, np.ceil(y.reshape(-1, 2).max(0)) + 2
    if np.any(hi - lo > _MAX_CANVAS * np.array([w, h])):
        return None
    cw, ch = (int(v) for v in hi - lo + 1)
    # canvas pixel k ↔ y = k + lo ↔ view pixel A (y, 1)
    H = A @ np.array([[1.0, 0, lo[0]], [0, 1.0, lo[1]], [0, 0, 1]])
    canvas = cv2.warpPerspective(img, H, (cw, ch), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=zero)
    return _DerotatedView(canvas, c, lo, q, size, zero)


def _covers(Hs: np.ndarray, w: int, h: int) -> np.ndarray:
    """(...,) True where every reference pixel lands inside the view one pixel in from its
    edge, within the outline :func:`_view_quads` draws (Hs: (..., 3, 3))."""
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float)
    p = np.einsum("...ij,cj->...ci", Hs, corners)
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
    inside = (p[..., 2] > 0) & (u >= 1) & (u <= w - 2) & (v >= 1) & (v <= h - 2)
    return inside.all(axis=-1)


@dataclasses.dataclass(frozen=True)
class SweepMinima:
    """Per-pixel summary of the cost curve over the planes, kept while sweeping.

    Attributes (all (H, W)): k best plane; c_best, c_left, c_right its cost and its
    neighbours'; c_second the best other local minimum (inf if none); n_views the views
    (reference included) that saw the pixel at the best plane.
    """

    k: np.ndarray
    c_best: np.ndarray
    c_left: np.ndarray
    c_right: np.ndarray
    c_second: np.ndarray
    n_views: np.ndarray


class _MinTracker:
    """Running best / second-best local minimum of the cost curve, three planes at a time.

    The masked updates are OpenCV's (``compare``, ``copyTo``): 2-2.5x faster than numpy's
    ``putmask`` on these 260k-pixel planes, and they were a sixth of the sweep's time.
    """

    def __init__(self, shape: tuple[int, int]):
        self.m1 = np.full(shape, np.inf, np.float32)
        self.m2 = np.full(shape, np.inf, np.float32)
        self.k = np.zeros(shape, np.int16)
        self.cl = np.zeros(shape, np.float32)
        self.cr = np.zeros(shape, np.float32)
        self.n = np.zeros(shape, np.uint8)
        self._better, self._below2, self._second = (np.empty(shape, np.uint8) for _ in range(3))

    def offer(self, idx: int, left: np.ndarray, c: np.ndarray, right: np.ndarray,
              n: np.ndarray, is_min: np.ndarray) -> None:
        """Plane ``idx`` with cost ``c`` is a local minimum where ``is_min`` (uint8, 255)."""
        better, below2, second = self._better, self._below2, self._second
        cv2.compare(c, self.m1, cv2.CMP_LT, dst=better)
        cv2.bitwise_and(better, is_min, dst=better)
        cv2.compare(c, self.m2, cv2.CMP_LT, dst=below2)
        cv2.bitwise_and(below2, is_min, dst=below2)
        # m1 <= m2, so "better" lies within "below2": their xor is below2 and not better.
        cv2.bitwise_xor(below2, better, dst=second)
        cv2.copyTo(self.m1, better, self.m2)
        cv2.copyTo(c, second, self.m2)
        cv2.copyTo(c, better, self.m1)
        np.putmask(self.k, better, idx)
        cv2.copyTo(left, better, self.cl)
        cv2.copyTo(right, better, self.cr)
        cv2.copyTo(n, better, self.n)

    def merge(self, other: _MinTracker) -> None:
        """Take in the minima another tracker found over other planes (later ones: ties
        keep this tracker's, as one tracker offered the planes in order would)."""
        better = other.m1 < self.m1
        second = np.minimum(np.where(better, self.m1, other.m1), np.minimum(self.m2, other.m2))
        for mine, theirs in ((self.m1, other.m1), (self.k, other.k), (self.cl, other.cl),
                             (self.cr, other.cr), (self.n, other.n)):
            np.putmask(mine, better, theirs)
        self.m2 = second.astype(np.float32)

    def result(self) -> SweepMinima:
        return SweepMinima(k=self.k, c_best=self.m1, c_left=self.cl, c_right=self.cr,
                           c_second=self.m2, n_views=self.n)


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
    plane_cost = _PlaneCost(operands(ref), [operands(v) for v in views], K, T_view_ref, depths,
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


def _sweep_run(plane_cost: _PlaneCost, start: int, stop: int, callback) -> _MinTracker:
    """Local minima among planes start..stop-1 (their neighbours' costs are computed too)."""
    n = len(plane_cost.depths)
    h, w = plane_cost.shape
    tracker = _MinTracker((h, w))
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


@dataclasses.dataclass(frozen=True)
class _PlaneGeometry:
    """Planes first..first+P-1: their homographies and the views' footprints on the reference.

    Attributes:
        Hs: (P, V, 3, 3) reference pixel → view pixel.
        covers: (P, V) the view holds every reference pixel (one pixel in from its edge).
        quad_ok: (P, V) the view's outline in the reference does not wrap behind it.
        quads16: (P, V, 4, 2) int32 that outline, in 1/16 pixels (for ``fillConvexPoly``).
        counts: (P, H, W) uint8 for the zncc cost: the views that see each pixel, the
            reference included; the views whose outline wraps are left out (the sweep adds
            their warped masks). None for the variance.
    """

    first: int
    Hs: np.ndarray
    covers: np.ndarray
    quad_ok: np.ndarray
    quads16: np.ndarray
    counts: np.ndarray | None


# Planes whose geometry is made at once: whole-array numpy work (which releases the GIL to
# the other sweep thread) instead of some thirty small calls per plane (which hold it).
_GEOMETRY_PLANES = 16


def _plane_geometry(A: np.ndarray, B: np.ndarray, depths: np.ndarray, first: int, w: int,
                    h: int, *, count: bool) -> _PlaneGeometry:
    """The geometry of planes ``first..`` (A, B: (V, 3, 3), H(d) = A + B / d)."""
    Hs = A[None] + B[None] / depths[:, None, None, None]                 # (P, V, 3, 3)
    covers = _covers(Hs, w, h)
    quads, quad_ok = _view_quads(np.linalg.inv(Hs), w, h)
    counts = None
    if count:
        lo, hi = footprint_spans(quads.reshape(-1, 4, 2), h, w)
        partial = (~covers & quad_ok).reshape(-1, 1)
        lo, hi = np.where(partial, lo, w), np.where(partial, hi, w - 1)
        counts = coverage_count(lo.reshape(*covers.shape, h), hi.reshape(*covers.shape, h), w)
        counts += (1 + covers.sum(axis=1)).astype(np.uint8)[:, None, None]
    return _PlaneGeometry(first, Hs, covers, quad_ok, np.rint(quads * 16).astype(np.int32),
                          counts)


class _PlaneCost:
    """The aggregated cost of one plane, ``(p, cost_out, count_out)``; its buffers are its
    own, so that each thread works on a :meth:`copy`."""

    def __init__(self, ref: Operands, views: Sequence[Operands], K, T_view_ref, depths, *,
                 cost: CostName, window: int):
        h, w = ref.as_ref.shape
        self.shape, self.depths, self.cost, self.window = (h, w), np.asarray(depths), cost, window
        # Views are warped as uint8 where they can be: OpenCV's fixed-point bilinear warp of
        # 8-bit images runs about twice as fast as its float32 one, and the warps are most
        # of the sweep's time. The sums (S, Q) stay float32.
        self.prep = [v.as_view for v in views]
        if len({p.dtype for p in self.prep}) > 1:
            self.prep = [p.astype(np.float32) for p in self.prep]
        self.ref_img = ref.as_ref
        self.zero = ZNCC_ZERO if cost == "zncc" else 0
        self.ref_sq = self.ref_img * self.ref_img
        # H(d) = K R K⁻¹ + K t e_zᵀ K⁻¹ / d for every view at once.
        K_inv = np.linalg.inv(K)
        Kt = T_view_ref[:, :3, 3] @ K.T                                  # (V, 3) K t
        self.A = np.einsum("ij,vjk,kl->vil", K, T_view_ref[:, :3, :3], K_inv)
        self.B = np.einsum("vi,l->vil", Kt, K_inv[2])
        self.geometry: _PlaneGeometry | None = None
        self.derot = [derotate_view(img, A_v, b, 1.0 / self.depths, (w, h), self.zero)
                      for img, A_v, b in zip(self.prep, self.A, Kt, strict=True)]
        self._buffers()

    def _buffers(self) -> None:
        h, w = self.shape
        self.ones = np.ones((h, w), np.uint8)
        self.warped = np.empty((h, w), self.prep[0].dtype if self.prep else np.float32)
        self.quad_mask = np.empty((h, w), np.uint8)
        self.S, self.Q, self.Nf = (np.empty((h, w), np.float32) for _ in range(3))

    def copy(self) -> _PlaneCost:
        """Shares the prepared views; has buffers of its own."""
        other = copy.copy(self)
        other._buffers()
        other.geometry = None
        return other

    def _geometry_of(self, p: int) -> tuple[_PlaneGeometry, int]:
        g = self.geometry
        if g is None or not g.first <= p < g.first + len(g.Hs):
            h, w = self.shape
            planes = slice(p, p + _GEOMETRY_PLANES)
            g = self.geometry = _plane_geometry(self.A, self.B, self.depths[planes], p, w, h,
                                                count=self.cost == "zncc")
        return g, p - g.first

    def __call__(self, p: int, c_out: np.ndarray, N: np.ndarray) -> None:
        S, Q, Nf = self.S, self.Q, self.Nf
        if self.cost == "zncc":
            S.fill(0.0)
        else:
            # The reference is view 0 of eq. 1: it starts the sums.
            np.copyto(S, self.ref_img)
            np.copyto(Q, self.ref_sq)
        self._view_sums(p, N)
        np.copyto(Nf, N)
        win = (self.window, self.window)
        if self.cost == "zncc":
            # 1 − mean_i ZNCC(ref, view_i) ≈ 1 − box(Î_ref · Σ_i Î_i) / (N − 1), with
            # Σ_i Î_i = S / ZNCC_SCALE undoing the quantisation (S holds q − ZNCC_ZERO).
            cv2.subtract(Nf, 1.0, dst=Nf)
            cv2.multiply(S, self.ref_img, dst=S, scale=1.0 / ZNCC_SCALE)
            cv2.divide(S, cv2.max(Nf, 1.0), dst=S)
            cv2.boxFilter(S, -1, win, dst=c_out, normalize=True, borderType=cv2.BORDER_REFLECT)
            cv2.subtract(1.0, c_out, dst=c_out)
        else:
            # eq. 1–2: ζ = (1/N) Σ I_i² − sᵀs, s = (1/N) Σ I_i.
            cv2.divide(S, Nf, dst=S)
            cv2.divide(Q, Nf, dst=Q)
            cv2.multiply(S, S, dst=S)
            cv2.subtract(Q, S, dst=Q)
            cv2.boxFilter(Q, -1, win, dst=c_out, normalize=True, borderType=cv2.BORDER_REFLECT)

    def _view_sums(self, p: int, N: np.ndarray) -> None:
        """Add the views' warps on plane p to S (and Q); N gets the views that see each pixel."""
        h, w = self.shape
        S, Q, warped, quad_mask = self.S, self.Q, self.warped, self.quad_mask
        g, i = self._geometry_of(p)
        Hs, covers, quad_ok, quads16 = g.Hs[i], g.covers[i], g.quad_ok[i], g.quads16[i]
        # ZNCC sums every view over the whole image: outside its footprint a view reads the
        # quantised zero, which adds nothing, and a sample on the footprint's rim, blended
        # with it, only weakens that view's correlation there. The count of views that see
        # each pixel comes from the footprints' outlines (far cheaper than a mask per view).
        # The variance cannot take that: an uncounted rim sample makes it negative, a false
        # best plane; it sums each partial view under its exact footprint mask.
        masked = self.cost != "zncc"
        if masked:
            np.copyto(N, 1 + int(np.count_nonzero(covers)))
        else:
            np.copyto(N, g.counts[i])
        for v, (img, H) in enumerate(zip(self.prep, Hs, strict=True)):
            if self.derot[v] is not None:
                self.derot[v].warp(p, warped)
            else:
                cv2.warpPerspective(img, H, (w, h), dst=warped, flags=_WARP_FLAGS,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=self.zero)
            mask = None
            if not covers[v] and (masked or not quad_ok[v]):
                if not quad_ok[v]:   # the footprint wraps behind the reference camera
                    cv2.warpPerspective(self.ones, H, (w, h), dst=quad_mask,
                                        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                        borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                else:
                    quad_mask.fill(0)
                    cv2.fillConvexPoly(quad_mask, quads16[v], 1, lineType=cv2.LINE_8, shift=4)
                cv2.add(N, quad_mask, dst=N)
                mask = quad_mask if masked else None
            cv2.accumulate(warped, S, mask=mask)
            if masked:
                cv2.accumulateSquare(warped, Q, mask=mask)
        if not masked:    # every view read the quantised zero where it does not see
            cv2.subtract(S, float(ZNCC_ZERO * len(self.prep)), dst=S)


def select_depth(m: SweepMinima, depths: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                np.ndarray]:
    """Winner-take-all depth refined by a parabola in inverse depth.

    Returns:
        depth (H, W), ratio (H, W) best / second local minimum, interior (H, W) bool (the
        minimum is not at the first or last plane).
    """
    n = len(depths)
    denom = m.c_left - 2.0 * m.c_best + m.c_right
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.where(denom > 0, 0.5 * (m.c_left - m.c_right) / denom, 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    inv = 1.0 / depths
    inv_refined = inv[m.k] + delta * (inv[1] - inv[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(np.isfinite(m.c_second) & (m.c_second > 0),
                         np.maximum(m.c_best, 0.0) / m.c_second, 0.0).astype(np.float32)
    interior = (m.k > 0) & (m.k < n - 1)
    return (1.0 / inv_refined).astype(np.float32), ratio, interior


def plane_sweep(ref: np.ndarray, views: Sequence[np.ndarray | Operands], K: np.ndarray,
                T_view_ref: np.ndarray, *, settings: SweepSettings = SweepSettings(),
                depth_range: tuple[float, float] | None = None,
                ref_mask: np.ndarray | None = None, callback=None,
                ref_operands: Operands | None = None) -> DepthMap:
    """Depth map of ``ref`` from ``views`` (see the module docstring).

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
                   window=settings.window, callback=callback, threads=settings.threads)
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

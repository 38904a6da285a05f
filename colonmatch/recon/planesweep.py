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
        window: side of the box window of the aggregation (pixels, odd).
        max_ratio: reject pixels whose best cost exceeds this fraction of the cost at the
            best other local minimum over the planes (ambiguous matches).
        min_texture: reject pixels whose local standard deviation (gray levels, in the
            window) is below this (textureless).
        min_view_fraction: reject pixels seen by fewer than this fraction of the views.
    """

    n_views: int = 32
    n_planes: int = 64
    depth_range: tuple[float, float] | None = None
    cost: CostName = "variance"
    window: int = 7
    max_ratio: float = 0.8
    min_texture: float = 2.0
    min_view_fraction: float = 0.5

    def __post_init__(self) -> None:
        if self.cost not in COSTS:
            raise InputError("cost", f"unknown cost {self.cost!r}; valid: {', '.join(COSTS)}")
        if self.n_views < 2:
            raise InputError("views", f"needs at least 2 views, got {self.n_views}")
        if self.n_planes < 3:
            raise InputError("planes", f"needs at least 3 planes, got {self.n_planes}")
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
        confidence: (H, W) float32 in [0, 1]: 1 − best/second-best cost.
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


def local_std(image: np.ndarray, window: int) -> np.ndarray:
    img = image.astype(np.float32)
    mu = cv2.blur(img, (window, window), borderType=cv2.BORDER_REFLECT)
    var = cv2.blur(img * img, (window, window), borderType=cv2.BORDER_REFLECT) - mu * mu
    return np.sqrt(np.maximum(var, 0.0))


def _covers(H: np.ndarray, w: int, h: int) -> bool:
    """True when every reference pixel lands inside the view (no per-pixel mask needed)."""
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float)
    p = corners @ H.T
    if np.any(p[:, 2] <= 0):
        return False
    uv = p[:, :2] / p[:, 2:]
    return bool(np.all((uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0)
                       & (uv[:, 1] <= h - 1)))


def sweep_cost_volume(ref: np.ndarray, views: Sequence[np.ndarray], K: np.ndarray,
                      T_view_ref: np.ndarray, depths: np.ndarray, *, cost: CostName = "variance",
                      window: int = 7) -> np.ndarray:
    """Aggregated cost for every plane.

    Args:
        ref: (H, W) reference image, gray levels.
        views: V images (H, W) of the other views.
        K: (3, 3) intrinsics shared by all images.
        T_view_ref: (V, 4, 4) reference-camera to view-camera transforms.
        depths: (P,) plane depths.

    Returns:
        (P, H, W) float32 window-aggregated cost (lower is better).
    """
    h, w = ref.shape
    if cost == "zncc":
        eps = 4.0
        prep = [normalise_local(v, window, eps) for v in views]
        ref_img = normalise_local(ref, window, eps)
    else:
        prep = [np.asarray(v, np.float32) for v in views]
        ref_img = np.asarray(ref, np.float32)
    ones = np.ones((h, w), np.uint8)
    warped = np.empty((h, w), np.float32)
    valid = np.empty((h, w), np.uint8)
    S = np.empty((h, w), np.float32)
    Q = np.empty((h, w), np.float32)
    N = np.empty((h, w), np.float32)
    volume = np.empty((len(depths), h, w), np.float32)
    for p, d in enumerate(depths):
        # The reference is view 0 of eq. 1: it starts the sums.
        if cost == "zncc":
            S.fill(0.0)
            N.fill(0.0)
        else:
            np.copyto(S, ref_img)
            cv2.multiply(ref_img, ref_img, dst=Q)
            N.fill(1.0)
        n_full = 0
        for img, T in zip(prep, T_view_ref, strict=True):
            H = plane_homography(K, K, T, d)
            cv2.warpPerspective(img, H, (w, h), dst=warped, flags=_WARP_FLAGS,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            if _covers(H, w, h):
                n_full += 1
                cv2.accumulate(warped, S)
                if cost != "zncc":
                    cv2.accumulateSquare(warped, Q)
            else:
                cv2.warpPerspective(ones, H, (w, h), dst=valid, flags=cv2.INTER_NEAREST
                                    | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                                    borderValue=0)
                cv2.accumulate(warped, S, mask=valid)
                if cost != "zncc":
                    cv2.accumulateSquare(warped, Q, mask=valid)
                cv2.accumulate(valid, N)
        if n_full:
            N += n_full
        if cost == "zncc":
            # 1 − mean_i ZNCC(ref, view_i): box(Î_ref · Σ_i Î_i) / N.
            cv2.multiply(S, ref_img, dst=S)
            cv2.divide(S, np.maximum(N, 1.0), dst=S)
            cv2.boxFilter(S, -1, (window, window), dst=volume[p], normalize=True,
                          borderType=cv2.BORDER_REFLECT)
            cv2.subtract(1.0, volume[p], dst=volume[p])
        else:
            # eq. 1–2: ζ = (1/N) Σ I_i² − sᵀs, s = (1/N) Σ I_i.
            cv2.divide(S, N, dst=S)
            cv2.divide(Q, N, dst=Q)
            cv2.multiply(S, S, dst=S)
            cv2.subtract(Q, S, dst=Q)
            cv2.boxFilter(Q, -1, (window, window), dst=volume[p], normalize=True,
                          borderType=cv2.BORDER_REFLECT)
    return volume


def select_depth(volume: np.ndarray, depths: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray, np.ndarray]:
    """Winner-take-all with parabola refinement in inverse depth.

    Returns:
        depth (H, W) refined, ratio (H, W) best / best-away cost, best cost (H, W),
        interior (H, W) bool: the minimum is not at the first or last plane.
    """
    n = len(depths)
    k = np.argmin(volume, axis=0)
    km, kp = np.clip(k - 1, 0, n - 1), np.clip(k + 1, 0, n - 1)
    c0 = np.take_along_axis(volume, k[None], 0)[0]
    cm = np.take_along_axis(volume, km[None], 0)[0]
    cp = np.take_along_axis(volume, kp[None], 0)[0]
    denom = cm - 2.0 * c0 + cp
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.where(denom > 0, 0.5 * (cm - cp) / denom, 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    inv = 1.0 / depths
    inv_refined = inv[k] + delta * (inv[1] - inv[0])
    # Ambiguity: the best other local minimum of the cost curve against the winner.
    is_min = np.ones(volume.shape, bool)
    np.less(volume[1:], volume[:-1], out=is_min[1:], where=True)
    is_min[:-1] &= volume[:-1] <= volume[1:]
    np.put_along_axis(is_min, k[None], False, 0)
    c2 = np.where(is_min, volume, np.inf).min(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(np.isfinite(c2) & (c2 > 0), np.maximum(c0, 0.0) / c2,
                         0.0).astype(np.float32)
    interior = (k > 0) & (k < n - 1)
    return (1.0 / inv_refined).astype(np.float32), ratio, c0, interior


def view_count(depth: np.ndarray, K: np.ndarray, T_view_ref: np.ndarray) -> np.ndarray:
    """(H, W) number of views (reference included) in which each pixel's point is inside."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    z = np.nan_to_num(depth, nan=1.0).astype(np.float64)
    X = np.linalg.solve(K, np.stack([u.ravel(), v.ravel(), np.ones(u.size)])) * z.ravel()
    count = np.ones(u.size, np.int32)
    for T in T_view_ref:
        Xv = T[:3, :3] @ X + T[:3, 3:4]
        p = K @ Xv
        with np.errstate(divide="ignore", invalid="ignore"):
            pu, pv = p[0] / p[2], p[1] / p[2]
        count += (Xv[2] > 0) & (pu >= 0) & (pu <= w - 1) & (pv >= 0) & (pv <= h - 1)
    return count.reshape(h, w)


def plane_sweep(ref: np.ndarray, views: Sequence[np.ndarray], K: np.ndarray,
                T_view_ref: np.ndarray, *, settings: SweepSettings = SweepSettings(),
                depth_range: tuple[float, float] | None = None,
                ref_mask: np.ndarray | None = None) -> DepthMap:
    """Depth map of ``ref`` from ``views`` (see the module docstring).

    Args:
        ref: (H, W) reference image (uint8 or float gray levels).
        views: V ≤ n_views − 1 images of the same size.
        K: (3, 3) pinhole intrinsics.
        T_view_ref: (V, 4, 4) reference-camera to view-camera transforms.
        depth_range: (near, far); overrides ``settings.depth_range``.
        ref_mask: (H, W) bool, True where the reference must not get a depth (highlights).
    """
    rng = depth_range if depth_range is not None else settings.depth_range
    if rng is None:
        raise InputError("depth-range", "no depth range given and none estimated")
    if len(views) == 0:
        raise InputError("views", "the plane sweep needs at least one view besides the reference")
    T_view_ref = np.asarray(T_view_ref, dtype=np.float64).reshape(-1, 4, 4)
    depths = inverse_depth_planes(rng[0], rng[1], settings.n_planes)
    volume = sweep_cost_volume(ref, views, K, T_view_ref, depths, cost=settings.cost,
                               window=settings.window)
    depth, ratio, best, interior = select_depth(volume, depths)
    del volume
    keep = interior & (ratio <= settings.max_ratio)
    keep &= local_std(ref, settings.window) >= settings.min_texture
    if ref_mask is not None:
        keep &= ~ref_mask
    n_seen = view_count(depth, K, T_view_ref)
    keep &= n_seen >= settings.min_view_fraction * (len(views) + 1)
    confidence = np.clip(1.0 - ratio, 0.0, 1.0).astype(np.float32)
    depth = np.where(keep, depth, np.nan).astype(np.float32)
    return DepthMap(depth=depth, confidence=np.where(keep, confidence, 0.0).astype(np.float32),
                    cost=best.astype(np.float32))

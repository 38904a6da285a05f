"""The sweep's geometry: planes, their homographies and each view's footprint on the reference.

A plane ``z_ref = d`` induces H(d) = A + B / d between the reference and a view. Where a
view does not hold the whole reference, its footprint (the view's outline mapped into the
reference) says which pixels it sees; the zncc cost counts those from the outlines alone.
"""

from __future__ import annotations

import dataclasses

import numpy as np


def inverse_depth_planes(near: float, far: float, n: int) -> np.ndarray:
    """(n,) plane depths from near to far, uniform in 1/d."""
    return 1.0 / np.linspace(1.0 / near, 1.0 / far, n)


def plane_homography(K_ref: np.ndarray, K_view: np.ndarray, T_view_ref: np.ndarray,
                     depth: float) -> np.ndarray:
    """Homography taking reference pixels to view pixels through the plane z_ref = depth.

    A point on the plane nᵀX = d (n = e_z) maps as X_view = R X + t = (R + t nᵀ/d) X, so
    H = K_view (R + t nᵀ/d) K_ref⁻¹ (the form R − t nᵀ/d belongs to the nᵀX + d = 0 convention).
    """
    R, t = T_view_ref[:3, :3], T_view_ref[:3, 3]
    n = np.array([0.0, 0.0, 1.0])
    return K_view @ (R + np.outer(t, n) / depth) @ np.linalg.inv(K_ref)


def _view_quads(H_invs: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Each view's image (one pixel in from the edge) in reference pixels: (..., 4, 2) and
    (...,) bool, False where the quad wraps behind the reference camera (H_invs: (..., 3, 3))."""
    corners = np.array([[1, 1, 1], [w - 2, 1, 1], [w - 2, h - 2, 1], [1, h - 2, 1]], float)
    p = np.einsum("...ij,cj->...ci", H_invs, corners)
    ok = (p[..., 2] > 1e-9).all(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        quads = np.clip(p[..., :2] / p[..., 2:], -1e5, 1e5)
    return np.nan_to_num(quads), ok


def _covers(Hs: np.ndarray, w: int, h: int) -> np.ndarray:
    """(...,) True where every reference pixel lands inside the view one pixel in from its
    edge, within the outline :func:`_view_quads` draws (Hs: (..., 3, 3))."""
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float)
    p = np.einsum("...ij,cj->...ci", Hs, corners)
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
    inside = (p[..., 2] > 0) & (u >= 1) & (u <= w - 2) & (v >= 1) & (v <= h - 2)
    return inside.all(axis=-1)


def footprint_spans(quads: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Each convex (V, 4, 2) quad's pixel centres per row: (V, H) first and last column,
    an empty row as (w, w − 1). From the four edges' half-planes."""
    p = np.asarray(quads, float)
    e = np.roll(p, -1, axis=1) - p                                       # (V, 4, 2)
    area = np.sum(p[..., 0] * np.roll(p[..., 1], -1, 1) - np.roll(p[..., 0], -1, 1) * p[..., 1], 1)
    sgn = np.where(area >= 0, 1.0, -1.0)[:, None, None]
    y = np.arange(h, dtype=float)[None, None, :]
    # Inside: sgn · (e_x (y − p_y) − e_y (x − p_x)) >= 0, i.e. a·x + b >= 0 per edge and row.
    # a is constant along the rows; the (V, 4, H) arrays are updated in place (a fresh
    # array per step cost more in page faults than in arithmetic).
    a = -sgn * e[..., 1:2]                                               # (V, 4, 1)
    b = y - p[..., 1:2]
    b *= e[..., 0:1]
    b += e[..., 1:2] * p[..., 0:1]
    b *= sgn
    horizontal = a == 0
    empty = (np.any(horizontal[..., 0, None] & (b < 0), axis=1) if horizontal.any()
             else np.zeros((len(p), h), bool))
    x = np.negative(b, out=b)
    with np.errstate(divide="ignore", invalid="ignore"):
        x /= a
    t = x - 1e-9
    np.ceil(t, out=t)
    np.copyto(t, -np.inf, where=~(a > 0))
    lo = t.max(axis=1)                                                   # (V, H)
    x += 1e-9
    np.floor(x, out=x)
    np.copyto(x, np.inf, where=~(a < 0))
    hi = x.min(axis=1)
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


@dataclasses.dataclass(frozen=True)
class PlaneGeometry:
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
GEOMETRY_PLANES = 16


def plane_geometry(A: np.ndarray, B: np.ndarray, depths: np.ndarray, first: int, w: int,
                   h: int, *, count: bool) -> PlaneGeometry:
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
    return PlaneGeometry(first, Hs, covers, quad_ok, np.rint(quads * 16).astype(np.int32),
                         counts)

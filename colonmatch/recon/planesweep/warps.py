"""A view's warps onto the planes made affine: the view resampled once, then one affine
warp per plane, 3-5x faster than a perspective warp per plane (:class:`DerotatedView`)."""

from __future__ import annotations

import cv2
import numpy as np

# Every per-plane warp, affine or projective: bilinear, the matrix maps reference to view.
WARP_FLAGS = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP


class DerotatedView:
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
        cv2.warpAffine(self.canvas, self.M[p], self.size, dst=dst, flags=WARP_FLAGS,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=self.zero)


# The resampled view may reach this far beyond the image (in image sizes) before the sweep
# falls back to the projective warp for it.
_MAX_CANVAS = 3.0


def derotate_view(img: np.ndarray, A: np.ndarray, b: np.ndarray, q: np.ndarray,
                  size: tuple[int, int], zero: float) -> DerotatedView | None:
    """The affine form of one view's plane warps (see :class:`DerotatedView`), or None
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
    return DerotatedView(canvas, c, lo, q, size, zero)

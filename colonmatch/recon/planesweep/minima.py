"""The running minima of the cost curve over the planes, and the depth chosen from them."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np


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


class MinTracker:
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
        self._idx = np.empty(shape, np.int16)     # the plane offered, to copy into k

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
        # k gets idx through a masked copy: numpy's putmask with a uint8 mask converts it
        # to bool first and was several times slower.
        self._idx.fill(idx)
        cv2.copyTo(self._idx, better, self.k)
        cv2.copyTo(left, better, self.cl)
        cv2.copyTo(right, better, self.cr)
        cv2.copyTo(n, better, self.n)

    def merge(self, other: MinTracker) -> None:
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

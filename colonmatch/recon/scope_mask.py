"""The scope's static mask: its dark border and the burnt-in overlay (text, icons, a clock).

Found once per reconstruction from frames spread over the selection
(:func:`detect_static_mask`), dilated, and masked out of tracking and depth as the
highlights are (:attr:`colonmatch.recon.frames.Frames.invalid`). A mask image given by
the user replaces the detection (:func:`colonmatch.recon.frames.read_mask_image`).
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import cv2
import numpy as np

OVERLAY_MIN_PX = 12     # static specks smaller than this (processed pixels) are not overlay


class MaskSettings(Protocol):
    """The mask fields of :class:`colonmatch.recon.frames.FrameSettings` (documented there),
    which is what every caller passes."""

    detect_mask: bool
    mask_samples: int
    border_level: float
    border_fraction: float
    overlay_std: float
    mask_dilate_px: int

@dataclasses.dataclass(frozen=True)
class FrameMask:
    """The static invalid-pixel mask of the processed frames (no features, no depth there).

    Attributes:
        invalid: (H, W) bool, True where a pixel is masked (dilated border and overlay).
        method: ``detected``, ``file`` (a mask image) or ``off``.
        file: the mask image as given (``file``), else None; name it with
            :func:`colonmatch.io.paths.recorded_path` before writing it anywhere.
        border_fraction: of the pixels, the dark border (before the dilation).
        overlay_fraction: of the pixels, the static overlay (before the dilation).
        n_samples: frames the detection looked at (0 for ``file`` and ``off``).
    """

    invalid: np.ndarray
    method: str
    file: str | None = None
    border_fraction: float = 0.0
    overlay_fraction: float = 0.0
    n_samples: int = 0

    @property
    def fraction(self) -> float:
        """Fraction of the pixels masked (dilation included)."""
        return float(self.invalid.mean()) if self.invalid.size else 0.0


def disk_kernel(r: int) -> np.ndarray | None:
    """The elliptic structuring element of a dilation by ``r`` pixels; None for 0."""
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)) if r > 0 else None


def detect_static_mask(samples: np.ndarray, settings: MaskSettings
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The scope's dark border and burnt-in overlay, from frames spread over a video.

    The border is what is dark (below ``border_level``) in at least ``border_fraction`` of the
    samples and connected to the image edge (the dark lumen ahead is dark too, but inside the
    picture). The overlay is what barely changes (std below ``overlay_std``) while the scene
    moves, and is not dark; static specks (a flat patch of wall) smaller than
    ``OVERLAY_MIN_PX`` after a closing are dropped, so that strokes and boxes remain. Without scene motion
    (median std of the rest below 4 × ``overlay_std``) nothing is overlay: it cannot be told.

    Args:
        samples: (S, H, W) uint8 processed gray frames.

    Returns:
        border, overlay: (H, W) bool each, not dilated.
    """
    samples = np.asarray(samples)
    s, h, w = samples.shape
    dark = (samples < settings.border_level).mean(axis=0) >= settings.border_fraction
    n, labels = cv2.connectedComponents(dark.view(np.uint8), connectivity=8)
    edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    edge = edge[edge > 0]
    border = np.isin(labels, edge) if len(edge) else np.zeros((h, w), bool)
    overlay = np.zeros((h, w), bool)
    if s >= 8:
        std = samples.astype(np.float32).std(axis=0)
        scene = ~border
        if scene.any() and float(np.median(std[scene])) >= 4 * settings.overlay_std:
            static = (std < settings.overlay_std) & ~dark & scene
            # Close the gaps between the strokes of a character, then drop the small specks
            # (static pixels of a flat patch of wall): a character's strokes, 1-2 px thin at
            # half size, would not survive an opening, but they outnumber a speck's pixels.
            u8 = cv2.morphologyEx(static.astype(np.uint8), cv2.MORPH_CLOSE,
                                  np.ones((3, 3), np.uint8))
            n, labels, stats, _ = cv2.connectedComponentsWithStats(u8, connectivity=8)
            big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= OVERLAY_MIN_PX)
            big = big[big > 0]
            overlay = np.isin(labels, big) & static
    return border, overlay


def static_mask(gray: np.ndarray, settings: MaskSettings) -> FrameMask:
    """The dilated border and overlay of the processed frames (``detected``), or an empty
    mask (``off``) when ``settings.detect_mask`` is False.

    Args:
        gray: (N, H, W) uint8 processed gray frames; up to ``settings.mask_samples`` of
            them, spread evenly, are looked at.
    """
    h, w = gray.shape[1:]
    if not settings.detect_mask:
        return FrameMask(invalid=np.zeros((h, w), bool), method="off")
    n = min(len(gray), max(settings.mask_samples, 2))
    pick = np.unique(np.linspace(0, len(gray) - 1, n).round().astype(int))
    border, overlay = detect_static_mask(gray[pick], settings)
    invalid = border | overlay
    kernel = disk_kernel(settings.mask_dilate_px)
    if kernel is not None and invalid.any():
        invalid = cv2.dilate(invalid.view(np.uint8), kernel).view(bool)
    return FrameMask(invalid=invalid, method="detected", border_fraction=float(border.mean()),
                     overlay_fraction=float(overlay.mean()), n_samples=len(pick))

"""Does the rendering from the registered camera look like the real frame? The line-up
figures, and the composites that show the two together.

Under the scope's own light the picture's low frequencies are geometry, so a right
registration's rendering (:class:`colonmatch.viewer.endoscopy.VirtualEndoscope`) lines up with
the frame (:func:`lineup`, :func:`image_lineup`); :func:`depth_agreement` compares the
rendered depth with a known one (a phantom's). :func:`blend`, :func:`flicker` and
:func:`side_by_side` put the two images together for the eye.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from colonmatch.errors import InputError

if TYPE_CHECKING:
    from colonmatch.viewer.endoscopy import Rendering

__all__ = ["DepthAgreement", "LineUp", "blend", "depth_agreement", "flicker", "image_lineup",
           "lineup", "side_by_side"]


@dataclasses.dataclass(frozen=True)
class LineUp:
    """How well a rendering lines up with the real frame (:func:`lineup`).

    Attributes:
        ncc: normalised cross-correlation of the band-passed luminances, in [−1, 1].
        hit_fraction: of the compared pixels, those where the rendering hit the wall (low
            when a wrong registration put the camera outside the colon, looking away).
        n_pixels: pixels compared.
    """

    ncc: float
    hit_fraction: float
    n_pixels: int


def lineup(real_rgb: np.ndarray, rendering: Rendering, *, valid: np.ndarray | None = None,
           sigma_frac: float = 0.02, background_frac: float = 0.1) -> LineUp:
    """The line-up figure of a real frame and the rendering from its registered camera.

    Under the scope's own light the picture's low frequencies are geometry: near wall is
    bright, the lumen ahead dark (1/d²), a fold or a polyp facing the tip brighter than wall
    seen edge-on. Both luminances are band-passed: a Gaussian blur (σ = ``sigma_frac`` × width)
    removes the mucosa's texture and vessels, which the CTC cannot see, and subtracting a wide
    blur (σ = ``background_frac`` × width) removes the frame-wide falloff that every view down
    a tube shares (on the phantom it let a wrong view along the same colon reach 0.88 when
    low-passed only). The normalised cross-correlation of the two is invariant to the exposures'
    gain and offset. Pixels where the rendering hits nothing count as black, as the far lumen
    is in the frame. On the phantom (tests/test_viewer_endoscopy.py) the right patch gives
    0.91–0.97 on every frame; wrong patches (the other polyp, far and random wall) at most
    0.76 on a frame and 0.59 averaged over the frames (0.43 over all of them): judge a
    registration by its mean over a few frames of the sweep, not by a single frame.

    Args:
        real_rgb: (H, W, 3) uint8 frame (:func:`frame_image`).
        rendering: at the same size.
        valid: (H, W) bool pixels to compare (e.g. not the scope's border); None = all.
    """
    real = np.asarray(real_rgb)
    h, w = rendering.hit.shape
    if real.shape[:2] != (h, w):
        raise InputError("real_rgb", f"is {real.shape[1]}×{real.shape[0]}, the rendering {w}×{h}")
    mask = np.ones((h, w), bool) if valid is None else np.asarray(valid, bool)
    return LineUp(ncc=image_lineup(real, rendering.image_rgb, valid=mask, sigma_frac=sigma_frac,
                                   background_frac=background_frac),
                  hit_fraction=float(rendering.hit[mask].mean()) if mask.any() else 0.0,
                  n_pixels=int(mask.sum()))


def image_lineup(real_rgb: np.ndarray, virtual_rgb: np.ndarray, *,
                 valid: np.ndarray | None = None, sigma_frac: float = 0.02,
                 background_frac: float = 0.1) -> float:
    """:func:`lineup`'s figure from the two images alone (what a browser shows): the
    normalised cross-correlation of their band-passed luminances over ``valid`` pixels."""
    import cv2

    real, virtual = np.asarray(real_rgb), np.asarray(virtual_rgb)
    if real.shape[:2] != virtual.shape[:2]:
        raise InputError("virtual_rgb", f"is {virtual.shape[1]}×{virtual.shape[0]}, the frame "
                         f"{real.shape[1]}×{real.shape[0]}")
    h, w = real.shape[:2]
    mask = np.ones((h, w), bool) if valid is None else np.asarray(valid, bool)

    def band(rgb):
        lum = _luminance(rgb)
        return (cv2.GaussianBlur(lum, (0, 0), max(0.5, sigma_frac * w))
                - cv2.GaussianBlur(lum, (0, 0), max(1.0, background_frac * w)))

    return _ncc(band(real), band(virtual), mask)


@dataclasses.dataclass(frozen=True)
class DepthAgreement:
    """Rendered depth against the frame's known depth (:func:`depth_agreement`).

    Attributes:
        median_rel_error: median |d_rendered − d_true| / d_true over pixels where both have
            a depth (NaN when there is none).
        compared_fraction: of the pixels with a true depth, those the rendering has too.
    """

    median_rel_error: float
    compared_fraction: float


def depth_agreement(depth_mm: np.ndarray, depth_true_mm: np.ndarray) -> DepthAgreement:
    """Median relative depth error of a rendering against a known depth map of the frame
    (a phantom's ``depth_gt/NNNNNN.npy``, or a reconstruction's depth × its scale), both
    z-depths in mm at the same pixels (NaN = none)."""
    d = np.asarray(depth_mm, np.float64)
    t = np.asarray(depth_true_mm, np.float64)
    if d.shape != t.shape:
        raise InputError("depth_true_mm", f"is {t.shape}, the rendering's depth {d.shape}")
    true = np.isfinite(t) & (t > 0)
    both = true & np.isfinite(d)
    if not both.any():
        return DepthAgreement(float("nan"), 0.0)
    rel = np.abs(d[both] - t[both]) / t[both]
    return DepthAgreement(float(np.median(rel)), float(both.sum() / true.sum()))


def _luminance(rgb: np.ndarray) -> np.ndarray:
    x = np.asarray(rgb, np.float32)
    return (0.299 * x[..., 0] + 0.587 * x[..., 1] + 0.114 * x[..., 2]).astype(np.float32)


def _ncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    x = a[mask].astype(np.float64)
    y = b[mask].astype(np.float64)
    if len(x) < 2:
        return float("nan")
    x -= x.mean()
    y -= y.mean()
    den = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / den) if den > 0 else 0.0


# ----- showing them together -----

def blend(real: np.ndarray, virtual: np.ndarray, alpha: float) -> np.ndarray:
    """(H, W, 3) uint8 ``(1 − alpha)·real + alpha·virtual``; alpha 0 = the real frame."""
    a = float(np.clip(alpha, 0.0, 1.0))
    r, v = _same_size(real, virtual)
    return np.round((1.0 - a) * r.astype(np.float32) + a * v.astype(np.float32)).astype(np.uint8)


def flicker(real: np.ndarray, virtual: np.ndarray, tick: int) -> np.ndarray:
    """The image to show at ``tick`` of a flicker (a GUI timer counts ticks): the real frame
    on even ticks, the rendering on odd ones. Misalignment shows as motion."""
    r, v = _same_size(real, virtual)
    return v if int(tick) % 2 else r


def side_by_side(real: np.ndarray, virtual: np.ndarray, *, gap_px: int = 4) -> np.ndarray:
    """One (H, 2W + gap, 3) uint8 image: the real frame left, the rendering right (for the
    PNG export). The rendering is resized to the frame's size when they differ."""
    r, v = _same_size(real, virtual)
    gap = np.zeros((r.shape[0], max(0, int(gap_px)), 3), np.uint8)
    return np.concatenate([r, gap, v], axis=1)


def _same_size(real: np.ndarray, virtual: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    r, v = _rgb(real, "real"), _rgb(virtual, "virtual")
    if v.shape[:2] != r.shape[:2]:
        v = cv2.resize(v, (r.shape[1], r.shape[0]), interpolation=cv2.INTER_AREA)
    return r, v


def _rgb(img: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise InputError(name, f"must be an (H, W, 3) uint8 image, got {a.shape} {a.dtype}")
    return a

"""The cost's operands: each image as the sweep reads it, made once per frame.

For ``"zncc"`` every image is normalised by its local mean and deviation (the window of the
aggregation) before it is warped, so that ZNCC costs one warp and one accumulate per view
and plane, like the variance; the copy that is warped is quantised to uint8, which OpenCV
warps about twice as fast as float32.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import cv2
import numpy as np

CostName = Literal["variance", "zncc"]
COSTS: tuple[str, ...] = ("variance", "zncc")


def _local_moments(image: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The image as float32, and its mean and variance over a box window."""
    img = image.astype(np.float32)
    mu = cv2.blur(img, (window, window), borderType=cv2.BORDER_REFLECT)
    var = cv2.blur(img * img, (window, window), borderType=cv2.BORDER_REFLECT) - mu * mu
    return img, mu, var


def normalise_local(image: np.ndarray, window: int, eps: float) -> np.ndarray:
    """(I − μ) / sqrt(σ² + eps) with μ, σ² over a box window: the per-pixel ZNCC operand."""
    img, mu, var = _local_moments(image, window)
    return (img - mu) / np.sqrt(np.maximum(var, 0.0) + eps)


def local_std(image: np.ndarray, window: int) -> np.ndarray:
    """σ over a box window (gray levels): the texture test of the depth map."""
    _, _, var = _local_moments(image, window)
    return np.sqrt(np.maximum(var, 0.0))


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

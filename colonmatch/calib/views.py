"""Whether a set of checkerboard views can determine the camera, and whether the fit did.

A low RMS does not make a camera right: views of one board pose fit any of many cameras to
a few hundredths of a pixel. :func:`check_views` refuses view sets that cannot determine the
camera (too few distinct poses, boards all parallel, a board covering little of the image),
and :func:`check_std` a fit whose standard deviations are large (:data:`MAX_REL_STD`).
"""

from __future__ import annotations

import math

import numpy as np

from colonmatch.calib.settings import CalibSettings
from colonmatch.errors import InputError
from colonmatch.io.intrinsics import (
    Intrinsics,
)

# corner of each lies within DUPLICATE_TOL of the image diagonal of a corner of the other.
DUPLICATE_TOL = 0.005
# Parallel boards (a board moved or turned in its own plane) leave the focal length
# undetermined (Zhang 2000, section 4, degenerate configurations): some two board normals
# must differ by this much.
MIN_TILT_DEG = 20.0
# Share of the cells of a COVERAGE_GRID x COVERAGE_GRID grid over the image that hold a
# corner of some view: the distortion is fitted only where corners are.
COVERAGE_GRID = 10
MIN_COVERAGE = 0.2
# The 95 % half-width (1.96 standard deviations) of fx, fy, cx, cy, over the value: at most
# 5 %, the bound of OpenCV's interactive calibration (its relErrEps).
MAX_REL_STD = 0.05


def too_few(n_found: int, n_frames: int, s: CalibSettings) -> str:
    cols, rows = s.board
    if n_found == n_frames:                 # the board is right; the views are too few
        return (f"a {cols}x{rows} checkerboard found in only {n_found} of {n_frames} frame(s), "
                f"every one; at least {s.min_views} views are needed: add views of the board "
                "at other poses")
    where = (f"no {cols}x{rows} checkerboard found in any of the {n_frames} frame(s)"
             if n_found == 0 else
             f"a {cols}x{rows} checkerboard found in only {n_found} of {n_frames} frame(s)")
    return (f"{where}; at least {s.min_views} views are needed. Check --board: it counts the "
            f"inner corners (a board of {cols + 1}x{rows + 1} squares is {cols}x{rows}); "
            "a wrong --board finds no board at all")


def distinct_poses(corners: list[np.ndarray], size: tuple[int, int]) -> int:
    """How many of the views show distinct board poses: a view whose every corner lies within
    :data:`DUPLICATE_TOL` of the image diagonal of a corner of an earlier distinct view, and
    the reverse, is the same pose (compared as point sets: the board's symmetry may number
    its corners either way)."""
    tol = DUPLICATE_TOL * math.hypot(*size)
    kept: list[np.ndarray] = []
    for c in corners:
        if not any(_set_distance(c, k) <= tol for k in kept):
            kept.append(c)
    return len(kept)


def _set_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two (M, 2) point sets, px."""
    from scipy.spatial import cKDTree

    return float(max(cKDTree(b).query(a)[0].max(), cKDTree(a).query(b)[0].max()))


def coverage(corners: list[np.ndarray], size: tuple[int, int]) -> float:
    """Share of the cells of a :data:`COVERAGE_GRID` square grid over the image that hold a
    corner of some view (0-1)."""
    pts = np.concatenate(corners)
    g = COVERAGE_GRID
    i = np.clip((pts[:, 0] / size[0] * g).astype(int), 0, g - 1)
    j = np.clip((pts[:, 1] / size[1] * g).astype(int), 0, g - 1)
    return len(set(zip(i.tolist(), j.tolist(), strict=True))) / g**2


def check_views(corners: list[np.ndarray], size: tuple[int, int], s: CalibSettings,
                source) -> None:
    """Refuse a view set that cannot determine the camera, before the fit (InputError naming
    ``source``). The criteria, each measured on the views that enter the fit:

    - at least ``min_views`` distinct board poses (:func:`distinct_poses`: corners of two
      views all within 0.5 % of the image diagonal of each other are one pose): copies of one
      view fit a wrong camera at an RMS of hundredths of a pixel;
    - the corners cover at least :data:`MIN_COVERAGE` (20 %) of the cells of a 10 x 10 grid
      over the image (:func:`coverage`): the distortion is known only where corners are.

    After the fit, some two board normals must differ by at least :data:`MIN_TILT_DEG`
    (20 degrees): parallel boards leave the focal length undetermined.
    """
    n = distinct_poses(corners, size)
    if n < s.min_views:
        raise InputError(source, f"{len(corners)} views but only {n} distinct board "
                         f"pose{'s' * (n != 1)}; need at least {s.min_views}, tilted by at least "
                         f"{MIN_TILT_DEG:g} degrees to each other (views whose corners lie "
                         f"within {100 * DUPLICATE_TOL:g} % of the image diagonal of another's "
                         "are one pose): move and tilt the board between views")
    share = coverage(corners, size)
    if share < MIN_COVERAGE:
        raise InputError(source, f"the board's corners cover only {100 * share:.0f} % of the "
                         f"image (cells of a {COVERAGE_GRID}x{COVERAGE_GRID} grid); need at "
                         f"least {100 * MIN_COVERAGE:.0f} %: bring the board closer and move it "
                         "over the whole image, its edges and corners too")


def check_tilt(normals: np.ndarray, s: CalibSettings, source) -> None:
    """Some two board normals (N, 3), camera frame, must differ by :data:`MIN_TILT_DEG`."""
    cos = np.clip(normals @ normals.T, -1.0, 1.0)
    spread = float(np.degrees(np.arccos(cos.min())))
    if not spread >= MIN_TILT_DEG:
        raise InputError(source, f"{len(normals)} views but the board planes differ by at most "
                         f"{spread:.1f} degrees; need at least {MIN_TILT_DEG:g} (parallel "
                         "boards do not determine the focal length): tilt the board, up to "
                         "45 degrees, about both its axes between views")


def check_std(k: Intrinsics, std: tuple[float, ...], n_views: int, source) -> None:
    """The 95 % half-width of fx, fy, cx, cy within :data:`MAX_REL_STD` of the value."""
    for name, sd in zip(("fx", "fy", "cx", "cy"), std, strict=True):
        value = getattr(k, name)
        rel = 1.96 * sd / abs(value) if value else math.inf
        if not rel <= MAX_REL_STD:
            raise InputError(source, f"the fit is uncertain: {name} {value:.1f} +- "
                             f"{1.96 * sd:.1f} px (95 %), {100 * rel:.1f} % of its value, more "
                             f"than {100 * MAX_REL_STD:g} %, from {n_views} views: add views "
                             "with the board tilted and spread over the whole image")



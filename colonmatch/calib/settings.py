"""The settings of ``colonmatch calibrate``: one frozen dataclass, saved in the calibration
record."""

from __future__ import annotations

import dataclasses

from colonmatch.io.intrinsics import CameraModel

# Zhang's method needs three views of a plane for K alone; five give the distortion a margin
# (and a wrong --board, found in no frame or in a stray one, falls short of it).
MIN_VIEWS = 5


@dataclasses.dataclass(frozen=True)
class CalibSettings:
    """What a calibration fits and from which frames.

    Attributes:
        board: (cols, rows) inner corners of the checkerboard (OpenCV's ``patternSize``):
            a board of 10 × 7 squares has 9 × 6.
        square_mm: side of a square; it scales the board poses only, not the intrinsics.
        model: ``pinhole`` | ``opencv`` | ``fisheye`` (module docstring).
        step: take every ``step``-th frame of the source (a video's neighbours look alike).
        max_views: at most this many views enter the fit, spread evenly over those found.
        min_views: fewer views with the board found is an error.
    """

    board: tuple[int, int]
    square_mm: float
    model: CameraModel = "opencv"
    step: int = 1
    max_views: int = 40
    min_views: int = MIN_VIEWS

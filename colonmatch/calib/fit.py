"""Camera calibration from checkerboard views (``colonmatch calibrate``).

Zhang's method as OpenCV implements it: the board's inner corners are found in each frame
(``findChessboardCorners``, refined by ``cornerSubPix``), then the camera is fitted to all
views at once, ``calibrateCamera`` for the ``pinhole`` and ``opencv`` models and
``cv2.fisheye.calibrate`` for ``fisheye``. The models (colonmatch/io/intrinsics.py):

- ``pinhole``: fx, fy, cx, cy, with the distortion fixed at zero;
- ``opencv``: and OpenCV's k1 k2 p1 p2 k3 (radial and tangential);
- ``fisheye``: OpenCV's equidistant model, k1..k4.

The result is the project's intrinsics JSON plus a ``calibration`` record (the fit's RMS
reprojection error, OpenCV's standard deviations of fx fy cx cy, the views, the board;
docs/formats.md).

A low RMS does not make a camera right: views of one board pose fit any of many cameras to
a few hundredths of a pixel. :func:`check_views` refuses view sets that cannot determine the
camera (too few distinct poses, boards all parallel, a board covering little of the image),
and a fit whose standard deviations are large is refused too (:data:`MAX_REL_STD`).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

from colonmatch.calib.settings import MIN_VIEWS, CalibSettings
from colonmatch.calib.views import check_std, check_tilt, check_views, too_few
from colonmatch.errors import InputError
from colonmatch.io.intrinsics import (
    CameraModel,
    Intrinsics,
    intrinsics_from_json,
)

_MODELS = ("pinhole", "opencv", "fisheye")
# A view set that determines the camera (check_views; OpenCV's calibration tutorial asks for
# the board at many poses, tilted, over the whole image). Two views are one pose when every

# Bounds of the settings: a real board has at most a few hundred corners a side, and a square
# between a micrometre and ten metres.
MAX_BOARD = 1000
SQUARE_MM_RANGE = (1e-3, 1e4)



@dataclasses.dataclass(frozen=True)
class CalibrationResult:
    """A fitted camera and how well it fits.

    Attributes:
        intrinsics: the camera, for the source's full-resolution frames.
        rms_px: root mean square reprojection error over every corner of every view used,
            pixels (sqrt of the mean squared distance between found and reprojected corner).
        n_views: views in the fit.
        per_view_rms_px: (n_views,) the same per view.
        std_px: OpenCV's standard deviations of (fx, fy, cx, cy), px
            (``calibrateCameraExtended``); None for ``fisheye``, whose fit gives none.
        frames: (n_views,) the source frame index of each view (0 = the first frame).
        n_frames: frames searched (after ``step``).
        n_found: frames in which the board was found (``n_views`` = min(n_found, max_views)).
        settings: the resolved settings.
        source: the frames, as given (for messages; the written record names it relatively).
    """

    intrinsics: Intrinsics
    rms_px: float
    n_views: int
    per_view_rms_px: tuple[float, ...]
    std_px: tuple[float, float, float, float] | None
    frames: tuple[int, ...]
    n_frames: int
    n_found: int
    settings: CalibSettings
    source: str

    def record(self, source_name: str) -> dict:
        """The ``calibration`` object of the intrinsics JSON (docs/formats.md)."""
        s = self.settings
        return {"source": source_name, "board": list(s.board), "square_mm": s.square_mm,
                "rms_px": self.rms_px, "n_views": self.n_views,
                "std_px": None if self.std_px is None else dict(
                    zip(("fx", "fy", "cx", "cy"), self.std_px, strict=True)),
                "per_view_rms_px": list(self.per_view_rms_px), "frames": list(self.frames),
                "n_frames": self.n_frames, "n_found": self.n_found, "step": s.step,
                "max_views": s.max_views}


def parse_board(text: str | tuple[int, int]) -> tuple[int, int]:
    """``"9x6"`` (or ``(9, 6)``) → (cols, rows) inner corners; InputError naming ``--board``."""
    if isinstance(text, str):
        m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", text)
        if not m:
            raise InputError("--board", f"expected COLSxROWS inner corners, e.g. 9x6; got "
                             f"{_shown(text)}")
        # Past nine digits the number is no board (and past 4300 int() refuses it).
        board = tuple(int(g) if len(g) <= 9 else MAX_BOARD + 1 for g in m.groups())
    else:
        try:
            board = tuple(int(v) for v in text)
        except (TypeError, ValueError, OverflowError):
            raise InputError("--board", f"expected (cols, rows), got {_shown(text)}") from None
    if len(board) != 2 or min(board) < 3 or max(board) > MAX_BOARD:
        raise InputError("--board", f"needs 3 to {MAX_BOARD} inner corners a side (OpenCV's "
                         f"pattern size), got {_shown(text)}")
    return board


def _shown(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def resolve_settings(board, square_mm, model, step, max_views, min_views) -> CalibSettings:
    """Check every setting (InputError naming the option) and return them resolved."""
    board = parse_board(board)
    lo, hi = SQUARE_MM_RANGE
    if isinstance(square_mm, bool) or not isinstance(square_mm, (int, float)) or not (
            math.isfinite(square_mm) and lo <= square_mm <= hi):
        raise InputError("--square", f"must be a square's side in mm ({lo:g} to {hi:g}), got "
                         f"{_shown(square_mm)}")
    if model not in _MODELS:
        raise InputError("--model", f"unknown camera model {model!r}; valid: {', '.join(_MODELS)}")
    for name, v, lo in (("--step", step, 1), ("min_views", min_views, 3),
                        ("--max-views", max_views, min_views)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise InputError(name, f"must be a whole number >= {lo}, got {v!r}")
    return CalibSettings(board=board, square_mm=float(square_mm), model=model, step=step,
                         max_views=max_views, min_views=min_views)


def calibrate(source: str | Path, *, board: tuple[int, int] | str, square_mm: float,
              model: CameraModel = "opencv", step: int = 1, max_views: int = 40,
              min_views: int = MIN_VIEWS,
              on_frame: Callable[[int, bool], None] | None = None) -> CalibrationResult:
    """Calibrate a camera from checkerboard images (a folder) or a video.

    Args:
        source: an image folder (natural order) or a video file
            (:func:`colonmatch.io.video.iter_raw_frames`).
        board, square_mm, model, step, max_views, min_views: :class:`CalibSettings`.
        on_frame: called with (frame index, board found) after each frame searched.

    Raises:
        InputError: a bad setting (naming the option); a source that cannot be read; the
            board found in fewer than ``min_views`` frames (naming the source: a wrong
            ``--board`` gives this too); views that cannot determine the camera
            (:func:`check_views`); a fit that fails or gives an impossible camera, or whose
            95 % interval (1.96 standard deviations, ``calibrateCameraExtended``) of fx, fy,
            cx or cy exceeds :data:`MAX_REL_STD` (5 %) of its value.
    """
    settings = resolve_settings(board, square_mm, model, step, max_views, min_views)
    found, n_frames, size = _find_corners(source, settings, on_frame)
    if len(found) < settings.min_views:
        raise InputError(source, too_few(len(found), n_frames, settings))
    # Spread the views over the whole source: a video's neighbours add little.
    keep = np.unique(np.linspace(0, len(found) - 1, min(len(found), settings.max_views))
                     .round().astype(int))
    views = [found[i] for i in keep]
    corners = [c for _, c in views]
    check_views(corners, size, settings, source)
    k, per_view, std, normals = _fit(corners, size, settings, source)
    check_tilt(normals, settings, source)
    if std is not None:
        check_std(k, std, len(views), source)
    n_points = np.full(len(views), settings.board[0] * settings.board[1])
    rms = float(np.sqrt(np.sum(np.square(per_view) * n_points) / n_points.sum()))
    return CalibrationResult(intrinsics=k, rms_px=rms, n_views=len(views),
                             per_view_rms_px=tuple(float(e) for e in per_view), std_px=std,
                             frames=tuple(i for i, _ in views), n_frames=n_frames,
                             n_found=len(found), settings=settings, source=str(source))



def _find_corners(source, s: CalibSettings, on_frame) -> tuple[list, int, tuple[int, int]]:
    """[(frame index, (M, 2) corners px)], frames searched, (width, height)."""
    import cv2

    from colonmatch.io.video import iter_raw_frames, to_gray8

    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    found, n, size = [], 0, None
    for frame in iter_raw_frames(source, step=s.step):
        n += 1
        gray = to_gray8(frame.image)
        size = (gray.shape[1], gray.shape[0])
        ok, corners = cv2.findChessboardCorners(gray, s.board, flags=flags)
        if ok:
            pts = corners.reshape(s.board[1], s.board[0], 2)
            # cornerSubPix's window must stay inside the four squares around a corner: under
            # half the shortest corner spacing in this view.
            spacing = min(np.linalg.norm(np.diff(pts, axis=0), axis=-1).min(),
                          np.linalg.norm(np.diff(pts, axis=1), axis=-1).min())
            half = int(np.clip(0.4 * spacing, 2, 11))
            corners = cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), criteria)
            found.append((frame.index, corners.reshape(-1, 2).astype(np.float64)))
        if on_frame is not None:
            on_frame(frame.index, bool(ok))
    return found, n, size


def _board_points(s: CalibSettings) -> np.ndarray:
    cols, rows = s.board
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], -1) * s.square_mm


def _fit(corners: list[np.ndarray], size: tuple[int, int], s: CalibSettings,
         source) -> tuple[Intrinsics, np.ndarray, tuple[float, ...] | None, np.ndarray]:
    """The camera fitted to all views, each view's RMS reprojection error (px), OpenCV's
    standard deviations of (fx, fy, cx, cy) (None for fisheye) and the (N, 3) board normals
    in the camera frame."""
    import cv2

    obj = _board_points(s)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    try:
        if s.model == "fisheye":
            flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
            _, K, D, rvecs, tvecs = cv2.fisheye.calibrate(
                [obj.reshape(1, -1, 3)] * len(corners), [c.reshape(1, -1, 2) for c in corners],
                size, np.eye(3), np.zeros(4), flags=flags, criteria=criteria)
            projected = [cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), r, t, K, D)[0]
                         for r, t in zip(rvecs, tvecs, strict=True)]
            std = None
        else:
            flags = 0
            if s.model == "pinhole":
                flags = (cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
                         | cv2.CALIB_FIX_K3)
            # calibrateCamera's fit, plus the standard deviations of its parameters.
            _, K, D, rvecs, tvecs, std_intrinsics, _, _ = cv2.calibrateCameraExtended(
                [obj.astype(np.float32)] * len(corners), [c.astype(np.float32) for c in corners],
                size, None, None, flags=flags, criteria=criteria)
            std = tuple(float(v) for v in np.asarray(std_intrinsics).ravel()[:4])
            projected = [cv2.projectPoints(obj, r, t, K, D)[0] for r, t in zip(rvecs, tvecs, strict=True)]
    except cv2.error as exc:
        reason = str(exc).strip().splitlines()[-1]
        raise InputError(source, f"the {s.model} calibration failed ({reason}): the views "
                         "may be too alike; use views of the board at different tilts") from None
    per_view = np.array([np.sqrt(np.mean(np.sum((p.reshape(-1, 2) - c) ** 2, -1)))
                         for p, c in zip(projected, corners, strict=True)])
    dist = [] if s.model == "pinhole" else [float(v) for v in np.asarray(D).ravel()[
        :4 if s.model == "fisheye" else 5]]
    normals = np.array([cv2.Rodrigues(np.asarray(r, np.float64).reshape(3))[0][:, 2]
                        for r in rvecs])
    if not np.all(np.isfinite(K)) or not np.all(np.isfinite(dist)) or not np.all(
            np.isfinite(per_view)):
        raise InputError(source, f"the {s.model} calibration diverged (non-finite values)")
    k = intrinsics_from_json(
        {"width": size[0], "height": size[1], "fx": float(K[0, 0]), "fy": float(K[1, 1]),
         "cx": float(K[0, 2]), "cy": float(K[1, 2]), "model": s.model, "dist": dist},
        source=f"{source} (calibration result)")
    return k, per_view, std, normals



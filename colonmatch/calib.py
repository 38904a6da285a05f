"""Camera calibration from checkerboard views (``colonmatch calibrate``).

Zhang's method as OpenCV implements it: the board's inner corners are found in each frame
(``findChessboardCorners``, refined by ``cornerSubPix``), then the camera is fitted to all
views at once, ``calibrateCamera`` for the ``pinhole`` and ``opencv`` models and
``cv2.fisheye.calibrate`` for ``fisheye``. The models (colonmatch/io/intrinsics.py):

- ``pinhole``: fx, fy, cx, cy, with the distortion fixed at zero;
- ``opencv``: and OpenCV's k1 k2 p1 p2 k3 (radial and tangential);
- ``fisheye``: OpenCV's equidistant model, k1..k4.

The result is the project's intrinsics JSON plus a ``calibration`` record (the fit's RMS
reprojection error, the views, the board; docs/formats.md).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import (
    CameraModel,
    Intrinsics,
    intrinsics_from_json,
    read_intrinsics_record,
    write_intrinsics,
)

_MODELS = ("pinhole", "opencv", "fisheye")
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


@dataclasses.dataclass(frozen=True)
class CalibrationResult:
    """A fitted camera and how well it fits.

    Attributes:
        intrinsics: the camera, for the source's full-resolution frames.
        rms_px: root mean square reprojection error over every corner of every view used,
            pixels (sqrt of the mean squared distance between found and reprojected corner).
        n_views: views in the fit.
        per_view_rms_px: (n_views,) the same per view.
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
                "per_view_rms_px": list(self.per_view_rms_px), "frames": list(self.frames),
                "n_frames": self.n_frames, "n_found": self.n_found, "step": s.step,
                "max_views": s.max_views}


def parse_board(text: str | tuple[int, int]) -> tuple[int, int]:
    """``"9x6"`` (or ``(9, 6)``) → (cols, rows) inner corners; InputError naming ``--board``."""
    if isinstance(text, str):
        m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", text)
        if not m:
            raise InputError("--board", f"expected COLSxROWS inner corners, e.g. 9x6; got {text!r}")
        board = (int(m[1]), int(m[2]))
    else:
        try:
            board = tuple(int(v) for v in text)
        except (TypeError, ValueError):
            raise InputError("--board", f"expected (cols, rows), got {text!r}") from None
    if len(board) != 2 or min(board) < 3:
        raise InputError("--board", f"needs at least 3 x 3 inner corners (OpenCV's pattern "
                         f"size), got {text!r}")
    return board


def resolve_settings(board, square_mm, model, step, max_views, min_views) -> CalibSettings:
    """Check every setting (InputError naming the option) and return them resolved."""
    board = parse_board(board)
    if isinstance(square_mm, bool) or not isinstance(square_mm, (int, float)) or not (
            math.isfinite(square_mm) and square_mm > 0):
        raise InputError("--square", f"must be a square's side in mm (> 0), got {square_mm!r}")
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
            ``--board`` gives this too); a fit that fails or gives an impossible camera.
    """
    settings = resolve_settings(board, square_mm, model, step, max_views, min_views)
    found, n_frames, size = _find_corners(source, settings, on_frame)
    if len(found) < settings.min_views:
        raise InputError(source, _too_few(len(found), n_frames, settings))
    # Spread the views over the whole source: a video's neighbours add little.
    keep = np.unique(np.linspace(0, len(found) - 1, min(len(found), settings.max_views))
                     .round().astype(int))
    views = [found[i] for i in keep]
    k, per_view = _fit([c for _, c in views], size, settings, source)
    n_points = np.full(len(views), settings.board[0] * settings.board[1])
    rms = float(np.sqrt(np.sum(np.square(per_view) * n_points) / n_points.sum()))
    return CalibrationResult(intrinsics=k, rms_px=rms, n_views=len(views),
                             per_view_rms_px=tuple(float(e) for e in per_view),
                             frames=tuple(i for i, _ in views), n_frames=n_frames,
                             n_found=len(found), settings=settings, source=str(source))


def _too_few(n_found: int, n_frames: int, s: CalibSettings) -> str:
    cols, rows = s.board
    where = (f"no {cols}x{rows} checkerboard found in any of the {n_frames} frame(s)"
             if n_found == 0 else
             f"a {cols}x{rows} checkerboard found in only {n_found} of {n_frames} frame(s)")
    return (f"{where}; at least {s.min_views} views are needed. Check --board: it counts the "
            f"inner corners (a board of {cols + 1}x{rows + 1} squares is {cols}x{rows}); "
            "a wrong --board finds no board at all")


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
         source) -> tuple[Intrinsics, np.ndarray]:
    """The camera fitted to all views, and each view's RMS reprojection error (px)."""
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
        else:
            flags = 0
            if s.model == "pinhole":
                flags = (cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
                         | cv2.CALIB_FIX_K3)
            _, K, D, rvecs, tvecs = cv2.calibrateCamera(
                [obj.astype(np.float32)] * len(corners), [c.astype(np.float32) for c in corners],
                size, None, None, flags=flags, criteria=criteria)
            projected = [cv2.projectPoints(obj, r, t, K, D)[0] for r, t in zip(rvecs, tvecs, strict=True)]
    except cv2.error as exc:
        reason = str(exc).strip().splitlines()[-1]
        raise InputError(source, f"the {s.model} calibration failed ({reason}): the views "
                         "may be too alike; use views of the board at different tilts") from None
    per_view = np.array([np.sqrt(np.mean(np.sum((p.reshape(-1, 2) - c) ** 2, -1)))
                         for p, c in zip(projected, corners, strict=True)])
    dist = [] if s.model == "pinhole" else [float(v) for v in np.asarray(D).ravel()[
        :4 if s.model == "fisheye" else 5]]
    if not np.all(np.isfinite(K)) or not np.all(np.isfinite(dist)) or not np.all(
            np.isfinite(per_view)):
        raise InputError(source, f"the {s.model} calibration diverged (non-finite values)")
    k = intrinsics_from_json(
        {"width": size[0], "height": size[1], "fx": float(K[0, 0]), "fy": float(K[1, 1]),
         "cx": float(K[0, 2]), "cy": float(K[1, 2]), "model": s.model, "dist": dist},
        source=f"{source} (calibration result)")
    return k, per_view


def check_out_file(out: str | Path, *, inputs=(), overwrite: bool = False) -> None:
    """Raise InputError unless the file ``out`` may be written: a ``.json`` name, not a folder,
    not an input and not inside an input folder (:func:`colonmatch.io.atomic.check_not_input`),
    and not existing unless ``overwrite``."""
    from colonmatch.io.atomic import check_not_input

    out = Path(out)
    if out.suffix.lower() != ".json":
        raise InputError(out, "--out must name a .json file (the intrinsics JSON)")
    if out.is_dir():
        raise InputError(out, "is a folder; --out names the file to write, e.g. intrinsics.json")
    check_not_input(out, inputs)
    if out.exists() and not overwrite:
        raise InputError(out, "exists (pass --overwrite to replace it)")


def calibrate_to_file(source: str | Path, out: str | Path, *, board: tuple[int, int] | str,
                      square_mm: float, model: CameraModel = "opencv", step: int = 1,
                      max_views: int = 40, overwrite: bool = False,
                      on_frame: Callable[[int, bool], None] | None = None) -> CalibrationResult:
    """:func:`calibrate`, then write ``out`` (intrinsics JSON with its ``calibration`` record)
    atomically. ``out`` is checked first (:func:`check_out_file`): no work is done for an
    output that would be refused."""
    from colonmatch.io.paths import recorded_path

    check_out_file(out, inputs=[source], overwrite=overwrite)
    res = calibrate(source, board=board, square_mm=square_mm, model=model, step=step,
                    max_views=max_views, on_frame=on_frame)
    check_out_file(out, inputs=[source], overwrite=overwrite)
    write_intrinsics(out, res.intrinsics,
                     calibration=res.record(recorded_path(source, Path(out).parent)))
    return res


def convert_intrinsics(src: str | Path, out: str | Path, *, overwrite: bool = False) -> Intrinsics:
    """Convert an OpenCV calibration file (YAML/XML, :func:`read_intrinsics`) into the
    intrinsics JSON; what it says of its fit (RMS, views, board) goes into ``calibration``."""
    from colonmatch.io.paths import recorded_path

    check_out_file(out, inputs=[src], overwrite=overwrite)
    k, record = read_intrinsics_record(src)
    record = {"source": recorded_path(src, Path(out).parent), **record}
    write_intrinsics(out, k, calibration=record)
    return k

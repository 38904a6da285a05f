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
# A view set that determines the camera (check_views; OpenCV's calibration tutorial asks for
# the board at many poses, tilted, over the whole image). Two views are one pose when every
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
# Bounds of the settings: a real board has at most a few hundred corners a side, and a square
# between a micrometre and ten metres.
MAX_BOARD = 1000
SQUARE_MM_RANGE = (1e-3, 1e4)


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
        raise InputError(source, _too_few(len(found), n_frames, settings))
    # Spread the views over the whole source: a video's neighbours add little.
    keep = np.unique(np.linspace(0, len(found) - 1, min(len(found), settings.max_views))
                     .round().astype(int))
    views = [found[i] for i in keep]
    corners = [c for _, c in views]
    check_views(corners, size, settings, source)
    k, per_view, std, normals = _fit(corners, size, settings, source)
    _check_tilt(normals, settings, source)
    if std is not None:
        _check_std(k, std, len(views), source)
    n_points = np.full(len(views), settings.board[0] * settings.board[1])
    rms = float(np.sqrt(np.sum(np.square(per_view) * n_points) / n_points.sum()))
    return CalibrationResult(intrinsics=k, rms_px=rms, n_views=len(views),
                             per_view_rms_px=tuple(float(e) for e in per_view), std_px=std,
                             frames=tuple(i for i, _ in views), n_frames=n_frames,
                             n_found=len(found), settings=settings, source=str(source))


def _too_few(n_found: int, n_frames: int, s: CalibSettings) -> str:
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


def _check_tilt(normals: np.ndarray, s: CalibSettings, source) -> None:
    """Some two board normals (N, 3), camera frame, must differ by :data:`MIN_TILT_DEG`."""
    cos = np.clip(normals @ normals.T, -1.0, 1.0)
    spread = float(np.degrees(np.arccos(cos.min())))
    if not spread >= MIN_TILT_DEG:
        raise InputError(source, f"{len(normals)} views but the board planes differ by at most "
                         f"{spread:.1f} degrees; need at least {MIN_TILT_DEG:g} (parallel "
                         "boards do not determine the focal length): tilt the board, up to "
                         "45 degrees, about both its axes between views")


def _check_std(k: Intrinsics, std: tuple[float, ...], n_views: int, source) -> None:
    """The 95 % half-width of fx, fy, cx, cy within :data:`MAX_REL_STD` of the value."""
    for name, sd in zip(("fx", "fy", "cx", "cy"), std, strict=True):
        value = getattr(k, name)
        rel = 1.96 * sd / abs(value) if value else math.inf
        if not rel <= MAX_REL_STD:
            raise InputError(source, f"the fit is uncertain: {name} {value:.1f} +- "
                             f"{1.96 * sd:.1f} px (95 %), {100 * rel:.1f} % of its value, more "
                             f"than {100 * MAX_REL_STD:g} %, from {n_views} views: add views "
                             "with the board tilted and spread over the whole image")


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


def check_out_file(out: str | Path, *, inputs=(), overwrite: bool = False) -> None:
    """Raise InputError unless the file ``out`` may be written: a ``.json`` name, not a folder,
    not an input and not inside an input folder (:func:`colonmatch.io.atomic.check_not_input`),
    in a folder that can be written, and not existing unless ``overwrite``.

    The rule of colonmatch/io/atomic.py for a single file: ``overwrite`` replaces only
    colonmatch's own output, here an intrinsics JSON that ``calibrate`` wrote
    (:func:`is_colonmatch_intrinsics`); any other file (the user's notes, a hand-written
    intrinsics JSON, a link, a device) is never replaced.
    """
    out = Path(out)
    try:
        _check_out_file(out, inputs, overwrite)
    except OSError as exc:          # a name too long for the file system, a loop on the way
        raise InputError(out, f"cannot be written ({exc.strerror or exc}); choose another "
                         "--out") from None


def _check_out_file(out: Path, inputs, overwrite: bool) -> None:
    from colonmatch.io.atomic import check_not_input

    if out.suffix.lower() != ".json":
        raise InputError(out, "--out must name a .json file (the intrinsics JSON)")
    if out.is_dir():
        raise InputError(out, "is a folder; --out names the file to write, e.g. intrinsics.json")
    check_not_input(out, inputs)
    if out.exists() or out.is_symlink():
        if not overwrite:
            raise InputError(out, "exists (pass --overwrite to replace it)")
        if out.is_symlink() or not out.is_file():
            what = "a symbolic link" if out.is_symlink() else "not a regular file"
            raise InputError(out, f"exists and is {what}, not an intrinsics JSON colonmatch "
                             "wrote: --overwrite replaces only that; choose another --out")
        if not is_colonmatch_intrinsics(out):
            raise InputError(out, "exists and is not an intrinsics JSON colonmatch wrote (no "
                             "calibration record in it): --overwrite replaces only that; "
                             "delete it yourself or choose another --out")
    _check_writable(out)


# An intrinsics JSON is a few kilobytes; a larger file is someone else's.
_MAX_OWN_JSON_BYTES = 1 << 20


def is_colonmatch_intrinsics(path: str | Path) -> bool:
    """``path`` is an intrinsics JSON ``calibrate`` wrote: valid intrinsics with the
    ``calibration`` record (an object naming its ``source``) that :func:`calibrate_to_file`
    and :func:`convert_intrinsics` write and a user's own file does not hold."""
    import json

    path = Path(path)
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > _MAX_OWN_JSON_BYTES:
            return False
        d = json.loads(path.read_text(encoding="utf-8"))
        intrinsics_from_json(d, source=path)
    except (OSError, ValueError):           # unreadable, not JSON, not intrinsics (InputError)
        return False
    record = d.get("calibration")
    return isinstance(record, dict) and isinstance(record.get("source"), str)


def _check_writable(out: Path) -> None:
    """Make and remove a probe folder in the nearest existing folder of ``out``: an
    unwritable folder fails here, before any work (a permission bit, a read-only mount or
    /proc and /sys show, for root too; ``os.access`` would not)."""
    import os
    import tempfile

    folder = next((p for p in out.parents if p.exists()), Path("."))
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".colonmatch-", suffix=".probe", dir=folder))
    except OSError as exc:
        raise InputError(out, f"cannot be written: the folder {folder} is not writable "
                         f"({exc.strerror or exc}); choose another --out") from None


def _write(out: str | Path, k: Intrinsics, record: dict) -> None:
    """write_intrinsics, an OS error (a folder made read-only meanwhile, a full disk) as one
    InputError naming ``out``."""
    try:
        write_intrinsics(out, k, calibration=record)
    except OSError as exc:
        raise InputError(out, f"cannot be written ({exc.strerror or exc}); choose another "
                         "--out") from None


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
    _write(out, res.intrinsics, res.record(recorded_path(source, Path(out).parent)))
    return res


def convert_intrinsics(src: str | Path, out: str | Path, *, overwrite: bool = False) -> Intrinsics:
    """Convert an OpenCV calibration file (YAML/XML, :func:`read_intrinsics`) into the
    intrinsics JSON; what it says of its fit (RMS, views, board) goes into ``calibration``."""
    from colonmatch.io.paths import recorded_path

    check_out_file(out, inputs=[src], overwrite=overwrite)
    k, record = read_intrinsics_record(src)
    record = {"source": recorded_path(src, Path(out).parent), **record}
    _write(out, k, record)
    return k

"""Frames for the reconstruction: read, upper field, resize, undistort, grayscale, masks.

The paper (Roth et al. 2014, Sec. 3) used "only the upper field of the interlaced video and
all video frames were resized to half size": a 1920×540 frame gives a 1920×270 field, resized
to 960×270. The same resampling is applied to the intrinsics, so that pixels and ``K`` agree.

Frames are streamed (:func:`iter_raw_frames`): only the selected frames, at processed size,
are kept, so an hour of video costs the memory of its selection, not of its length. The
scope's dark border and burnt-in overlay text are found once (:func:`detect_static_mask`) and
masked out of tracking and depth, as the highlights are.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
from collections.abc import Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")
SCAN_SAMPLES = 8        # frames :func:`detect_interlaced` looks at (the first of the selection)
OVERLAY_MIN_PX = 12     # static specks smaller than this (processed pixels) are not overlay


@dataclasses.dataclass(frozen=True)
class FrameSettings:
    """How raw frames become the grayscale images of the sweep.

    Attributes:
        upper_field: keep rows 0, 2, 4, ... (the paper's choice for interlaced video); False
            for progressive video; None = detect combing (:func:`detect_interlaced`).
        scale: (sx, sy) resize after the field; (0.5, 1.0) turns 1920×270 into 960×270,
            (1.0, 1.0) keeps full size; None = half size for the scan found: (0.5, 1.0) on a
            field, (0.5, 0.5) on a full frame.
        start: first frame of the selection, in seconds (float) or a frame index (int);
            None = the first frame. The selection is ``[start, end)``.
        end: the selection's end (excluded), in seconds (float) or a frame index (int);
            None = past the last frame.
        step: keep every ``step``-th frame of the selection.
        specular_threshold: gray level (0–255) at and above which a pixel is a highlight.
        specular_dilate_px: radius of the dilation of the highlight mask.
        black_level: a frame whose 99th percentile is below this is black.
        max_saturated_fraction: a frame with more highlight than this is saturated.
        detect_mask: find the scope's dark border and static overlay (:func:`detect_static_mask`)
            and mask them; False = mask nothing (unless a mask image is given).
        mask_samples: frames, spread over the selection, the detection looks at.
        border_level: gray level below which a pixel is dark (the scope's border).
        border_fraction: a border pixel is dark in at least this fraction of the samples.
        overlay_std: gray levels: a pixel that varies less than this across the samples,
            while the scene moves, is burnt-in overlay (text, icons, a clock).
        mask_dilate_px: radius of the dilation of the border and overlay masks.
    """

    upper_field: bool | None = True
    scale: tuple[float, float] | None = (0.5, 1.0)
    start: float | int | None = None
    end: float | int | None = None
    step: int = 1
    specular_threshold: float = 235.0
    specular_dilate_px: int = 3
    black_level: float = 8.0
    max_saturated_fraction: float = 0.5
    detect_mask: bool = True
    mask_samples: int = 32
    border_level: float = 20.0
    border_fraction: float = 0.9
    overlay_std: float = 2.0
    mask_dilate_px: int = 3

    def __post_init__(self) -> None:
        _check_range(self.start, self.end, self.step)      # a bad range fails before any work

    def resolved(self, upper_field: bool) -> FrameSettings:
        """These settings with the scan (``upper_field``) and ``scale`` filled in."""
        scale = self.scale if self.scale is not None else (0.5, 1.0) if upper_field else (0.5, 0.5)
        return dataclasses.replace(self, upper_field=bool(upper_field),
                                   scale=tuple(float(v) for v in scale))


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

    def summary(self) -> dict:
        """What reconstruction.json records (the file named by the caller)."""
        return {"method": self.method, "fraction": round(self.fraction, 6),
                "border_fraction": round(self.border_fraction, 6),
                "overlay_fraction": round(self.overlay_fraction, 6),
                "n_samples": self.n_samples}


@dataclasses.dataclass(frozen=True)
class Frames:
    """Preprocessed frames.

    Attributes:
        gray: (N, H, W) uint8 undistorted grayscale images.
        specular: (N, H, W) bool masks of what must not be tracked or get a depth: the
            (dilated) highlights, and the static mask (``mask``) in every frame.
        intrinsics: pinhole intrinsics of ``gray``.
        source: where the frames came from (for messages).
        times_s: (N,) float64 time of each frame in the video, seconds; NaN for an image
            folder or arrays (no clock).
        indices: (N,) int64 index of each frame in its source (video, folder or array).
        mask: the static mask already merged into ``specular``; None = none was made.
        settings: the resolved settings (scan and scale filled in); None when not known.
    """

    gray: np.ndarray
    specular: np.ndarray
    intrinsics: Intrinsics
    source: str
    times_s: np.ndarray | None = None
    indices: np.ndarray | None = None
    mask: FrameMask | None = None
    settings: FrameSettings | None = None

    def __post_init__(self) -> None:
        n = len(self.gray)
        if self.indices is None:
            object.__setattr__(self, "indices", np.arange(n, dtype=np.int64))
        if self.times_s is None:
            object.__setattr__(self, "times_s", np.full(n, np.nan))

    def __len__(self) -> int:
        return len(self.gray)

    @property
    def has_clock(self) -> bool:
        """True when every frame has a video time (``times_s`` finite)."""
        return bool(len(self.times_s)) and bool(np.all(np.isfinite(self.times_s)))


@dataclasses.dataclass(frozen=True)
class RawFrame:
    """One decoded frame, as :func:`iter_raw_frames` yields it.

    Attributes:
        index: the frame's index in its source (0 = first frame of the video or folder).
        time_s: its time in the video, in seconds (``index / fps``); NaN for an image folder,
            which has no clock.
        image: (H, W, 3) BGR or (H, W) gray, uint8, full resolution (an image folder's
            16-bit images keep their type).
    """

    index: int
    time_s: float
    image: np.ndarray


def natural_key(name: str) -> tuple:
    """Sort key that orders the numbers in a name as numbers: ``2.png`` before ``10.png``."""
    parts = re.split(r"([0-9]+)", name.lower())     # text, number, text, ...
    return (tuple(int(p) if i % 2 else p for i, p in enumerate(parts)), name)


def iter_raw_frames(source: str | Path, *, start: float | int | None = None,
                    end: float | int | None = None, step: int = 1) -> Iterator[RawFrame]:
    """Stream the frames of a video file or an image folder, one at a time.

    Only the frame being yielded is held: an hour of 1080p streams in the memory of one frame.
    The range is half open, ``[start, end)``, and every ``step``-th frame of it is yielded
    (``start``, ``start + step``, ...). A **float** bound is in seconds of the video's clock, an
    **int** bound is a frame index (``start=12.5`` is the frame shown at 12.5 s, ``start=300``
    the 301st frame); ``None`` is the first / past the last frame.

    A video's frame times come from its timestamps (OpenCV's ``CAP_PROP_POS_MSEC``), or
    ``index / fps`` where the container gives none. An image folder is taken in natural order
    (``frame2.png`` before ``frame10.png``); it has no clock, so its ``time_s`` is NaN and its
    range must be given in frame indices. Frames before ``start`` and between steps are
    decoded (videos) but not converted or kept; a folder's skipped images are not read.

    Raises:
        InputError: a missing source, an empty folder, an unreadable or odd-sized image, a
            video that decodes no frame, a bad range or step (naming the option).
    """
    start, end, step = _check_range(start, end, step)
    path = Path(source)
    if path.is_dir():
        yield from _iter_folder(path, start, end, step)
    elif not path.is_file():
        raise InputError(path, "frames not found (expected a video file or an image folder)")
    else:
        decoded = [0]                              # frames OpenCV decoded, kept or not
        yield from _iter_video_cv2(path, start, end, step, decoded)
        if decoded[0] == 0:                        # OpenCV without a video backend
            yield from _iter_video_ffmpeg(path, start, end, step)


def _check_range(start, end, step) -> tuple:
    from numbers import Integral, Real

    for name, v in (("start", start), ("end", end)):
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, Real) or not math.isfinite(v) or v < 0:
            raise InputError(f"--{name}", f"must be a time in seconds (float) or a frame "
                             f"index (int), >= 0; got {v!r}")
    if isinstance(step, bool) or not isinstance(step, Integral) or step < 1:
        raise InputError("--step", f"must be a whole number >= 1 (every STEP-th frame), "
                         f"got {step!r}")
    if (start is not None and end is not None and isinstance(start, Integral) == isinstance(
            end, Integral) and end <= start):
        raise InputError("--end", f"must lie after --start ({start!r}), got {end!r}")
    start = int(start) if isinstance(start, Integral) else start
    end = int(end) if isinstance(end, Integral) else end
    return start, end, int(step)


def _before_start(index: int, time_s: float, start) -> bool:
    if start is None:
        return False
    return index < start if isinstance(start, int) else time_s < start - 1e-9


def _past_end(index: int, time_s: float, end) -> bool:
    if end is None:
        return False
    return index >= end if isinstance(end, int) else time_s >= end - 1e-9


class _Selection:
    """The range ``[start, end)`` and ``step`` of a stream, decided frame by frame: every
    ``step``-th frame counted from the first one in the range."""

    def __init__(self, start, end, step: int):
        self.start, self.end, self.step, self.first = start, end, step, None

    def __call__(self, index: int, time_s: float) -> str:
        """"stop" (past the end), "skip" or "keep" for the frame at ``index``, ``time_s``."""
        if _past_end(index, time_s, self.end):
            return "stop"
        if _before_start(index, time_s, self.start):
            return "skip"
        if self.first is None:
            self.first = index
        return "skip" if (index - self.first) % self.step else "keep"


def _iter_folder(path: Path, start, end, step) -> Iterator[RawFrame]:
    files = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES),
                   key=lambda p: natural_key(p.name))
    if not files:
        raise InputError(path, f"no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
    if isinstance(start, float) or isinstance(end, float):
        raise InputError(path, "an image folder has no clock: give --start/--end as frame "
                         "indices (whole numbers), not seconds")
    first = None
    for i in range(start or 0, len(files) if end is None else min(end, len(files)), step):
        f = files[i]
        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f, "cannot be read as an image")
        if first is None:
            first = (f, img.shape, img.dtype, _describe(img))
        elif img.shape != first[1] or img.dtype != first[2]:
            raise InputError(f, f"is {_describe(img)}, but {first[0].name} is "
                             f"{first[3]}: the frames must share one size and type")
        yield RawFrame(index=i, time_s=float("nan"), image=img)


def _iter_video_cv2(path: Path, start, end, step, decoded: list[int]) -> Iterator[RawFrame]:
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            return
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        index, last_t, select = -1, -math.inf, _Selection(start, end, step)
        while True:
            # grab() decodes without the colour conversion: frames we skip cost no copy.
            if not cap.grab():
                return
            index += 1
            decoded[0] = index + 1
            t = _frame_time(cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0, index, fps, last_t)
            last_t = t
            what = select(index, t)
            if what == "stop":
                return
            if what == "skip":
                continue
            ok, img = cap.retrieve()
            if not ok:
                return
            yield RawFrame(index=index, time_s=t, image=img)
    finally:
        cap.release()


def _frame_time(t_pos: float, index: int, fps: float, last_t: float) -> float:
    """The container's timestamp, to the microsecond (as TUM files write it); ``index / fps``
    where it has none (0 or not increasing), kept increasing."""
    t = round(t_pos, 6) if math.isfinite(t_pos) else math.nan
    if t > last_t and (index == 0 or t > 0):
        return t
    if fps <= 0:
        return math.nan
    return max(round(index / fps, 6), round(last_t + 1e-6, 6))


def _iter_video_ffmpeg(path: Path, start, end, step) -> Iterator[RawFrame]:
    """Fallback reader for OpenCV builds without a video backend (streams, like OpenCV)."""
    import imageio_ffmpeg

    no_frames = InputError(path, "no frames could be decoded from the video")
    try:
        reader = imageio_ffmpeg.read_frames(str(path), pix_fmt="bgr24")
        meta = next(reader)
    except (OSError, RuntimeError, StopIteration):
        raise no_frames from None
    w, h = meta["size"]
    fps = float(meta.get("fps") or 0.0)
    index, select = -1, _Selection(start, end, step)
    try:
        for index, b in enumerate(reader):
            t = round(index / fps, 6) if fps > 0 else float("nan")
            what = select(index, t)
            if what == "stop":
                return
            if what == "keep":
                yield RawFrame(index=index, time_s=t,
                               image=np.frombuffer(b, np.uint8).reshape(h, w, 3).copy())
    except (OSError, RuntimeError):
        pass
    finally:
        reader.close()
    if index < 0:
        raise no_frames


def read_raw_frames(source: str | Path) -> list[np.ndarray]:
    """Read a whole video file or folder of images as a list of BGR/gray arrays.

    Holds every frame in memory: for short clips and tests. The reconstruction streams
    (:func:`iter_raw_frames`). A folder's images are taken in natural order and must share one
    size and pixel type. The frames must show motion: a video of identical frames holds no
    parallax to reconstruct from.

    Raises:
        InputError: naming the folder, video or first odd image, and what is wrong.
    """
    path = Path(source)
    frames = [f.image for f in iter_raw_frames(path)]
    if not frames:
        raise InputError(path, "no frames could be decoded from the video")
    _check_motion(frames, path)
    return frames


def _describe(img: np.ndarray) -> str:
    channels = 1 if img.ndim == 2 else img.shape[2]
    return f"{img.shape[1]}×{img.shape[0]} {img.dtype} with {channels} channel(s)"


class _MotionCheck:
    """Frames without motion, checked as they stream: InputError when every frame equals the
    first (within 1 gray level, codec rounding). Holds the first frame only, and stops
    comparing at the first frame that differs (usually the second)."""

    def __init__(self) -> None:
        self.first: np.ndarray | None = None
        self.moved = False
        self.n = 0

    def add(self, img: np.ndarray) -> None:
        self.n += 1
        if self.moved:
            return
        if self.first is None:
            self.first = img
        elif img.shape != self.first.shape or cv2.absdiff(img, self.first).max() > 1:
            self.moved, self.first = True, None

    def check(self, source) -> None:
        if self.n >= 2 and not self.moved:     # fewer: prepare_frames reports too few frames
            raise InputError(source, f"no motion: the {self.n} frames are identical, "
                             "nothing to reconstruct from")


def _check_motion(frames: list[np.ndarray], source) -> None:
    check = _MotionCheck()
    for img in frames:
        check.add(img)
        if check.moved:
            return
    check.check(source)


def processed_intrinsics(k: Intrinsics, settings: FrameSettings) -> Intrinsics:
    """Intrinsics of the field/resized frames (distortion kept: it lives in normalised coords).

    ``settings`` must say the scan (``upper_field`` True or False, see
    :meth:`FrameSettings.resolved`); ``scale`` None is half size for it.
    """
    if settings.upper_field is None:
        raise ValueError("upper_field is None (detect the scan first: FrameSettings.resolved)")
    settings = settings.resolved(settings.upper_field)
    if settings.upper_field:
        k = k.upper_field()
    return k.scaled(*settings.scale)


def undistort_maps(k: Intrinsics) -> tuple[np.ndarray, np.ndarray] | None:
    if k.model == "pinhole" or not any(k.dist):
        return None
    size = (k.width, k.height)
    dist = np.asarray(k.dist, dtype=np.float64)
    if k.model == "fisheye":
        return cv2.fisheye.initUndistortRectifyMap(k.K, dist, np.eye(3), k.K, size, cv2.CV_32FC1)
    return cv2.initUndistortRectifyMap(k.K, dist, None, k.K, size, cv2.CV_32FC1)


def _gray_of(img: np.ndarray) -> np.ndarray:
    """(H, W) uint8 gray of a BGR or gray frame (other types stretched to their maximum)."""
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(float(img.max()), 1.0))
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


class _Processor:
    """Full-resolution frame → processed gray: field, resize, undistort (one frame at a time)."""

    def __init__(self, k_full: Intrinsics, settings: FrameSettings) -> None:
        self.settings = settings
        self.k = processed_intrinsics(k_full, settings)
        self.maps = undistort_maps(self.k)

    def __call__(self, img: np.ndarray, *, interpolation: int = cv2.INTER_AREA) -> np.ndarray:
        g = _gray_of(img)
        if self.settings.upper_field:
            g = g[0::2]
        if g.shape != (self.k.height, self.k.width):
            g = cv2.resize(g, (self.k.width, self.k.height), interpolation=interpolation)
        if self.maps is not None:
            g = cv2.remap(g, self.maps[0], self.maps[1], cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
        return g


def detect_interlaced(images: Iterable[np.ndarray]) -> bool:
    """Whether frames are interlaced with motion between their fields (combing).

    In a progressive frame, neighbouring rows are at least as alike as rows two apart; in an
    interlaced frame whose fields were taken at different instants, row ``2i`` is more like
    row ``2i + 2`` (same field) than like row ``2i + 1`` (the other field). The test is the
    median over the frames of mean|row r − row r+1| / mean|row r − row r+2| > 1. A frame
    without motion between its fields cannot tell; such a video is taken as interlaced only
    when most frames show combing.

    Args:
        images: full-resolution frames, (H, W) gray or (H, W, 3) BGR.
    """
    ratios = []
    for img in images:
        g = _gray_of(img).astype(np.float32)
        if g.shape[0] < 4:
            continue
        d1 = float(np.abs(g[1:] - g[:-1]).mean())
        d2 = float(np.abs(g[2:] - g[:-2]).mean())
        if d2 > 0.5:                     # a flat frame says nothing
            ratios.append(d1 / d2)
    return bool(ratios) and float(np.median(ratios)) > 1.0


def _disk(r: int) -> np.ndarray | None:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)) if r > 0 else None


def detect_static_mask(samples: np.ndarray, settings: FrameSettings = FrameSettings()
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


def read_mask_image(path: str | Path, k_full: Intrinsics, settings: FrameSettings) -> np.ndarray:
    """A mask image (white = valid, black = masked) as an (H, W) bool invalid mask at
    processed size. It may be drawn on a full-resolution frame (it is then fielded, resized and
    undistorted as the frames are) or at the processed size.

    Raises:
        InputError: naming the file when it cannot be read or has neither size.
    """
    path = Path(path)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None
    if img is None:
        raise InputError(path, "mask image not found or not readable (white = valid)")
    proc = _Processor(k_full, settings)
    h, w = img.shape
    if (w, h) == (k_full.width, k_full.height):
        img = proc(img, interpolation=cv2.INTER_AREA)
    elif (w, h) != (proc.k.width, proc.k.height):
        raise InputError(path, f"mask is {w}×{h}; expected the video's {k_full.width}×"
                         f"{k_full.height} or the processed frames' {proc.k.width}×"
                         f"{proc.k.height}")
    return img < 128


def _selection(n: int, settings: FrameSettings) -> range:
    """Frame indices of an array of ``n`` frames that the settings' range and step select."""
    start, end, step = _check_range(settings.start, settings.end, settings.step)
    if isinstance(start, float) or isinstance(end, float):
        raise InputError("--start/--end", "frames given as arrays have no clock: give the "
                         "range as frame indices (whole numbers), not seconds")
    return range(start or 0, n if end is None else min(end, n), step)


def prepare_frames(raw: Iterable[np.ndarray] | np.ndarray, intrinsics: Intrinsics, *,
                   settings: FrameSettings = FrameSettings(), source: str = "frames",
                   mask: str | Path | None = None) -> Frames:
    """Field, resize, undistort, grayscale and mask raw frames.

    Args:
        raw: N frames, each (H, W) gray or (H, W, 3) BGR, uint8, full resolution; the
            settings' ``start``/``end`` (frame indices) and ``step`` select among them.
        intrinsics: of the full-resolution frame; its size must match ``raw``.
        mask: a mask image (white = valid) instead of detecting the border and overlay.
    """
    raw = list(raw) if not isinstance(raw, np.ndarray) else raw
    sel = _selection(len(raw), settings)
    frames = (RawFrame(index=i, time_s=float("nan"), image=raw[i]) for i in sel)
    return _prepare(frames, intrinsics, settings=settings, source=str(source), mask=mask,
                    check_motion=False)


def _prepare(stream: Iterable[RawFrame], intrinsics: Intrinsics, *, settings: FrameSettings,
             source: str, mask: str | Path | None, check_motion: bool) -> Frames:
    """The one preparation of :func:`prepare_frames` and :func:`load_frames`: keeps only the
    processed frames (one full-resolution frame at a time, plus the first for the motion
    check)."""
    stream = iter(stream)
    if settings.upper_field is None:        # the scan from the selection's first frames
        head = list(itertools.islice(stream, SCAN_SAMPLES))
        settings = settings.resolved(detect_interlaced(f.image for f in head))
        stream = itertools.chain(head, stream)
    else:
        settings = settings.resolved(settings.upper_field)
    proc: _Processor | None = None
    motion = _MotionCheck()
    gray, times, indices = [], [], []
    size0 = None
    for f in stream:
        h, w = f.image.shape[:2]
        if size0 is None:
            size0 = (w, h)
            if size0 != (intrinsics.width, intrinsics.height):
                raise InputError(source, f"frames are {w}×{h} but the intrinsics are for "
                                 f"{intrinsics.width}×{intrinsics.height}")
            proc = _Processor(intrinsics, settings)
        elif (w, h) != size0:
            raise InputError(source, f"frame {f.index} is {w}×{h}, frame "
                             f"{indices[0]} is {size0[0]}×{size0[1]}")
        if check_motion:
            motion.add(f.image)
        gray.append(proc(f.image))
        times.append(f.time_s)
        indices.append(f.index)
    if check_motion:
        motion.check(source)
    if len(gray) < 2:
        raise InputError(source, f"needs at least 2 frames for a reconstruction, got "
                         f"{len(gray)}{_range_note(settings)}")
    gray = np.stack(gray)
    specular = gray >= settings.specular_threshold
    kernel = _disk(settings.specular_dilate_px)
    for i in range(len(gray)):
        if np.percentile(gray[i], 99) < settings.black_level:
            raise InputError(source, f"frame {indices[i]} is black (99th percentile below "
                             f"{settings.black_level:g})")
        if specular[i].mean() > settings.max_saturated_fraction:
            raise InputError(source, f"frame {indices[i]} is saturated ({specular[i].mean():.0%}"
                             f" of pixels at or above {settings.specular_threshold:g})")
        if kernel is not None:
            specular[i] = cv2.dilate(specular[i].view(np.uint8), kernel).view(bool)
    static = _static_mask(gray, intrinsics, settings, mask)
    if static.invalid.any():
        specular |= static.invalid          # tracking and the sweep avoid it as a highlight
    pinhole = dataclasses.replace(proc.k, model="pinhole", dist=())
    return Frames(gray=gray, specular=specular, intrinsics=pinhole, source=str(source),
                  times_s=np.asarray(times, dtype=np.float64),
                  indices=np.asarray(indices, dtype=np.int64), mask=static, settings=settings)


def _range_note(settings: FrameSettings) -> str:
    if settings.start is None and settings.end is None and settings.step == 1:
        return ""
    return (f" in the selection (start {settings.start!r}, end {settings.end!r}, "
            f"step {settings.step})")


def _static_mask(gray: np.ndarray, k_full: Intrinsics, settings: FrameSettings,
                 mask: str | Path | None) -> FrameMask:
    h, w = gray.shape[1:]
    if mask is not None:
        return FrameMask(invalid=read_mask_image(mask, k_full, settings), method="file",
                         file=str(mask))
    if not settings.detect_mask:
        return FrameMask(invalid=np.zeros((h, w), bool), method="off")
    n = min(len(gray), max(settings.mask_samples, 2))
    pick = np.unique(np.linspace(0, len(gray) - 1, n).round().astype(int))
    border, overlay = detect_static_mask(gray[pick], settings)
    invalid = border | overlay
    kernel = _disk(settings.mask_dilate_px)
    if kernel is not None and invalid.any():
        invalid = cv2.dilate(invalid.view(np.uint8), kernel).view(bool)
    return FrameMask(invalid=invalid, method="detected", border_fraction=float(border.mean()),
                     overlay_fraction=float(overlay.mean()), n_samples=len(pick))


def load_frames(source: str | Path | Frames | np.ndarray | list, intrinsics: Intrinsics, *,
                settings: FrameSettings = FrameSettings(),
                mask: str | Path | None = None) -> Frames:
    """Read (streamed, if a path) and prepare frames; a :class:`Frames` passes through unchanged.

    Only the frames of the settings' range and step are kept, at processed size: memory is
    bounded by the selection, never by the video's length.

    Args:
        mask: a mask image (white = valid, black = masked; full-resolution or processed size)
            used instead of detecting the border and overlay.
    """
    if isinstance(source, Frames):
        return source
    if isinstance(source, (str, Path)):
        stream = iter_raw_frames(source, start=settings.start, end=settings.end,
                                 step=settings.step)
        return _prepare(stream, intrinsics, settings=settings, source=str(source), mask=mask,
                        check_motion=True)
    return prepare_frames(source, intrinsics, settings=settings, mask=mask)

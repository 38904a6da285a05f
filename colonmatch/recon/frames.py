"""Frames for the reconstruction: upper field, resize, undistort, grayscale, masks.

The paper (Roth et al. 2014, Sec. 3) used "only the upper field of the interlaced video and
all video frames were resized to half size": a 1920×540 frame gives a 1920×270 field, resized
to 960×270. The same resampling is applied to the intrinsics, so that pixels and ``K`` agree.

Frames are streamed (:func:`colonmatch.io.video.iter_raw_frames`): only the selected frames,
at processed size, are kept, so an hour of video costs the memory of its selection, not of
its length. The scope's dark border and burnt-in overlay text are found once
(:mod:`colonmatch.recon.scope_mask`) and masked out of tracking and depth, as the
highlights are (:attr:`Frames.invalid`).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics
from colonmatch.io.video import (
    MotionCheck,
    RawFrame,
    check_frame_range,
    iter_raw_frames,
    read_image,
    to_gray8,
)
from colonmatch.recon.scope_mask import FrameMask, disk_kernel, static_mask

SCAN_SAMPLES = 8        # frames :func:`detect_interlaced` looks at (the first of the selection)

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
        detect_mask: find the scope's dark border and static overlay
            (:func:`colonmatch.recon.scope_mask.detect_static_mask`)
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
        check_frame_range(self.start, self.end, self.step)      # a bad range fails before any work

    def resolved(self, upper_field: bool) -> FrameSettings:
        """These settings with the scan (``upper_field``) and ``scale`` filled in."""
        scale = self.scale if self.scale is not None else (0.5, 1.0) if upper_field else (0.5, 0.5)
        return dataclasses.replace(self, upper_field=bool(upper_field),
                                   scale=tuple(float(v) for v in scale))


@dataclasses.dataclass(frozen=True)
class Frames:
    """Preprocessed frames.

    Attributes:
        gray: (N, H, W) uint8 undistorted grayscale images.
        invalid: (N, H, W) bool, True where a pixel must not be tracked or get a depth:
            the (dilated) specular highlights, and the static mask (``mask``) in every frame.
        intrinsics: pinhole intrinsics of ``gray``.
        source: where the frames came from (for messages).
        times_s: (N,) float64 time of each frame in the video, seconds; NaN for an image
            folder or arrays (no clock).
        indices: (N,) int64 index of each frame in its source (video, folder or array).
        mask: the static mask already merged into ``invalid``; None = none was made.
        settings: the resolved settings (scan and scale filled in); None when not known.
    """

    gray: np.ndarray
    invalid: np.ndarray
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
    """(map_x, map_y), (H, W) float32 each, for ``cv2.remap`` of an image of ``k`` onto its
    pinhole (the same ``K``, no distortion); None when ``k`` has no distortion."""
    if k.model == "pinhole" or not any(k.dist):
        return None
    size = (k.width, k.height)
    dist = np.asarray(k.dist, dtype=np.float64)
    if k.model == "fisheye":
        return cv2.fisheye.initUndistortRectifyMap(k.K, dist, np.eye(3), k.K, size, cv2.CV_32FC1)
    return cv2.initUndistortRectifyMap(k.K, dist, None, k.K, size, cv2.CV_32FC1)


class FrameProcessor:
    """Full-resolution frame → processed frame: field, resize, undistort (one at a time).

    Calling it gives the gray image the reconstruction uses; :meth:`resample` does the same
    steps on any image (a colour frame, a mask) drawn on the full-resolution frame.
    """

    def __init__(self, k_full: Intrinsics, settings: FrameSettings) -> None:
        self.settings = settings
        self.k = processed_intrinsics(k_full, settings)
        self.maps = undistort_maps(self.k)

    def __call__(self, img: np.ndarray, *, interpolation: int = cv2.INTER_AREA) -> np.ndarray:
        """(H, W) uint8 processed gray of a raw frame (:func:`colonmatch.io.video.to_gray8`)."""
        return self.resample(to_gray8(img), interpolation=interpolation)

    def resample(self, img: np.ndarray, *, interpolation: int = cv2.INTER_AREA) -> np.ndarray:
        """``img`` (full resolution, any channels) at the processed size and undistorted."""
        if self.settings.upper_field:
            img = img[0::2]
        if img.shape[:2] != (self.k.height, self.k.width):
            img = cv2.resize(img, (self.k.width, self.k.height), interpolation=interpolation)
        if self.maps is not None:
            img = cv2.remap(img, self.maps[0], self.maps[1], cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
        return img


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
        g = to_gray8(img).astype(np.float32)
        if g.shape[0] < 4:
            continue
        d1 = float(np.abs(g[1:] - g[:-1]).mean())
        d2 = float(np.abs(g[2:] - g[:-2]).mean())
        if d2 > 0.5:                     # a flat frame says nothing
            ratios.append(d1 / d2)
    return bool(ratios) and float(np.median(ratios)) > 1.0


def read_mask_image(path: str | Path, k_full: Intrinsics, settings: FrameSettings) -> np.ndarray:
    """A mask image (white = valid, black = masked) as an (H, W) bool invalid mask at
    processed size. It may be drawn on a full-resolution frame (it is then fielded, resized and
    undistorted as the frames are) or at the processed size.

    Raises:
        InputError: naming the file when it cannot be read or has neither size.
    """
    path = Path(path)
    img = read_image(path, cv2.IMREAD_GRAYSCALE) if path.is_file() else None
    if img is None:
        raise InputError(path, "mask image not found or not readable (white = valid)")
    proc = FrameProcessor(k_full, settings)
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
    start, end, step = check_frame_range(settings.start, settings.end, settings.step)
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
    proc: FrameProcessor | None = None
    motion = MotionCheck()
    gray, times, indices = [], [], []
    size0 = None
    for f in stream:
        h, w = f.image.shape[:2]
        if size0 is None:
            size0 = (w, h)
            if size0 != (intrinsics.width, intrinsics.height):
                raise InputError(source, f"frames are {w}×{h} but the intrinsics are for "
                                 f"{intrinsics.width}×{intrinsics.height}")
            proc = FrameProcessor(intrinsics, settings)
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
    invalid = gray >= settings.specular_threshold          # the highlights
    kernel = disk_kernel(settings.specular_dilate_px)
    for i in range(len(gray)):
        if np.percentile(gray[i], 99) < settings.black_level:
            raise InputError(source, f"frame {indices[i]} is black (99th percentile below "
                             f"{settings.black_level:g})")
        if invalid[i].mean() > settings.max_saturated_fraction:
            raise InputError(source, f"frame {indices[i]} is saturated ({invalid[i].mean():.0%}"
                             f" of pixels at or above {settings.specular_threshold:g})")
        if kernel is not None:
            invalid[i] = cv2.dilate(invalid[i].view(np.uint8), kernel).view(bool)
    static = _static_mask(gray, intrinsics, settings, mask)
    if static.invalid.any():
        invalid |= static.invalid           # tracking and the sweep avoid it as a highlight
    pinhole = dataclasses.replace(proc.k, model="pinhole", dist=())
    return Frames(gray=gray, invalid=invalid, intrinsics=pinhole, source=str(source),
                  times_s=np.asarray(times, dtype=np.float64),
                  indices=np.asarray(indices, dtype=np.int64), mask=static, settings=settings)


def _range_note(settings: FrameSettings) -> str:
    if settings.start is None and settings.end is None and settings.step == 1:
        return ""
    return (f" in the selection (start {settings.start!r}, end {settings.end!r}, "
            f"step {settings.step})")


def _static_mask(gray: np.ndarray, k_full: Intrinsics, settings: FrameSettings,
                 mask: str | Path | None) -> FrameMask:
    """The given mask image (``file``), else the detected (or ``off``) one."""
    if mask is not None:
        return FrameMask(invalid=read_mask_image(mask, k_full, settings), method="file",
                         file=str(mask))
    return static_mask(gray, settings)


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

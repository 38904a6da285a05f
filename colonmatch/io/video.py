"""Frames in: videos and image folders, streamed, and the H.264 writer of the generated videos.

Every reader of frames goes through :func:`iter_raw_frames` (a video file or an image
folder, one frame at a time, a range and a step) and takes a frame's gray with
:func:`to_gray8`; :func:`natural_key` is the one frame-order rule (also of a COLMAP
model's image names). What a reconstruction does with the frames (field, resize,
undistort, masks) is :mod:`colonmatch.recon.frames`.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from colonmatch.errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")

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
    start, end, step = check_frame_range(start, end, step)
    path = Path(source)
    if path.is_dir():
        yield from _iter_folder(path, start, end, step)
    elif path.is_symlink() and not path.exists():
        raise InputError(path, "is a symbolic link to nothing (missing, or a loop of links): "
                         "give the video file or image folder itself")
    elif not path.is_file():
        raise InputError(path, "frames not found (expected a video file or an image folder)")
    else:
        decoded = [0]                              # frames OpenCV decoded, kept or not
        yield from _iter_video_cv2(path, start, end, step, decoded)
        if decoded[0] == 0:                        # OpenCV without a video backend
            yield from _iter_video_ffmpeg(path, start, end, step)



def check_frame_range(start, end, step) -> tuple:
    from numbers import Integral, Real

    def option(name: str, v) -> str:      # a frame index comes from --start-frame/--end-frame
        return f"--{name}-frame" if isinstance(v, Integral) and not isinstance(v, bool) \
            else f"--{name}"

    for name, v in (("start", start), ("end", end)):
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, Real) or not math.isfinite(v) or v < 0:
            raise InputError(option(name, v), f"must be a time in seconds (float) or a frame "
                             f"index (int), >= 0; got {v!r}")
    if isinstance(step, bool) or not isinstance(step, Integral) or step < 1:
        raise InputError("--step", f"must be a whole number >= 1 (every STEP-th frame), "
                         f"got {step!r}")
    if (start is not None and end is not None and isinstance(start, Integral) == isinstance(
            end, Integral) and end <= start):
        raise InputError(option("end", end), f"must lie after {option('start', start)} "
                         f"({start!r}), got {end!r}")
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
        img = read_image(f, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f, "cannot be read as an image")
        if first is None:
            first = (f, img.shape, img.dtype, _describe(img))
        elif img.shape != first[1] or img.dtype != first[2]:
            raise InputError(f, f"is {_describe(img)}, but {first[0].name} is "
                             f"{first[3]}: the frames must share one size and type")
        yield RawFrame(index=i, time_s=float("nan"), image=img)


def read_image(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray | None:
    """``cv2.imread`` for any file name: None when the file cannot be read or decoded.

    The bytes are read by Python and decoded by OpenCV (``cv2.imdecode``, the same decoders):
    ``cv2.imread`` ends the process (a segmentation fault) on a name that is not UTF-8.
    """
    try:
        data = np.fromfile(path, dtype=np.uint8)
        return cv2.imdecode(data, flags) if data.size else None
    except (OSError, ValueError, cv2.error):      # cv2.error: a header past OpenCV's pixel limit
        return None


def opencv_name(path: Path) -> str:
    """``path`` as the text OpenCV opens; an :class:`InputError` naming it when it is not
    UTF-8, which OpenCV cannot take (it ends the process on one)."""
    try:
        str(path).encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(ascii(str(path)), "its name is not valid UTF-8, which OpenCV's video "
                         "reader cannot open: rename the file") from None
    return str(path)


def _iter_video_cv2(path: Path, start, end, step, decoded: list[int]) -> Iterator[RawFrame]:
    cap = cv2.VideoCapture(opencv_name(path))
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


class MotionCheck:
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
        if self.n >= 2 and not self.moved:     # fewer: the reconstruction reports too few
            raise InputError(source, f"no motion: the {self.n} frames are identical, "
                             "nothing to reconstruct from")


def _check_motion(frames: list[np.ndarray], source) -> None:
    check = MotionCheck()
    for img in frames:
        check.add(img)
        if check.moved:
            return
    check.check(source)


def to_uint8(img: np.ndarray) -> np.ndarray:
    """``img`` as uint8: itself when it is, else stretched to its maximum (16-bit images of a
    folder, float images); channels kept."""
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(float(img.max()), 1.0))
    return img


def to_gray8(img: np.ndarray) -> np.ndarray:
    """(H, W) uint8 gray of a BGR, BGRA or gray frame (:func:`to_uint8`, then OpenCV's gray)."""
    img = to_uint8(img)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def h264_writer(path: str | Path, size_wh: tuple[int, int], fps: float, *, threads: int = 2):
    """An imageio-ffmpeg writer (already primed: ``send`` RGB uint8 frames, then ``close``).

    CRF 12 (near lossless, so the reconstruction sees the rendering, not the codec), and
    x264 bit-exact without metadata: identical bytes run to run.
    """
    import imageio_ffmpeg

    writer = imageio_ffmpeg.write_frames(
        str(path), tuple(size_wh), fps=fps, codec="libx264", quality=None, macro_block_size=2,
        ffmpeg_log_level="error",
        output_params=["-crf", "12", "-preset", "medium", "-threads", str(threads),
                       "-fflags", "+bitexact", "-flags:v", "+bitexact", "-map_metadata", "-1"])
    writer.send(None)
    return writer

"""Frames for the reconstruction: read, upper field, resize, undistort, grayscale, specular mask.

The paper (Roth et al. 2014, Sec. 3) used "only the upper field of the interlaced video and
all video frames were resized to half size": a 1920×540 frame gives a 1920×270 field, resized
to 960×270. The same resampling is applied to the intrinsics, so that pixels and ``K`` agree.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import cv2
import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")


@dataclasses.dataclass(frozen=True)
class FrameSettings:
    """How raw frames become the grayscale images of the sweep.

    Attributes:
        upper_field: keep rows 0, 2, 4, ... (the paper's choice for interlaced video).
        scale: (sx, sy) resize after the field; (0.5, 1.0) turns 1920×270 into 960×270.
        specular_threshold: gray level (0–255) at and above which a pixel is a highlight.
        specular_dilate_px: radius of the dilation of the highlight mask.
        black_level: a frame whose 99th percentile is below this is black.
        max_saturated_fraction: a frame with more highlight than this is saturated.
    """

    upper_field: bool = True
    scale: tuple[float, float] = (0.5, 1.0)
    specular_threshold: float = 235.0
    specular_dilate_px: int = 3
    black_level: float = 8.0
    max_saturated_fraction: float = 0.5


@dataclasses.dataclass(frozen=True)
class Frames:
    """Preprocessed frames.

    Attributes:
        gray: (N, H, W) uint8 undistorted grayscale images.
        specular: (N, H, W) bool highlight masks (dilated).
        intrinsics: pinhole intrinsics of ``gray``.
        source: where the frames came from (for messages).
    """

    gray: np.ndarray
    specular: np.ndarray
    intrinsics: Intrinsics
    source: str

    def __len__(self) -> int:
        return len(self.gray)


def natural_key(name: str) -> tuple:
    """Sort key that orders the numbers in a name as numbers: ``2.png`` before ``10.png``."""
    parts = re.split(r"([0-9]+)", name.lower())     # text, number, text, ...
    return (tuple(int(p) if i % 2 else p for i, p in enumerate(parts)), name)


def read_raw_frames(source: str | Path) -> list[np.ndarray]:
    """Read a video file or a folder of images as a list of BGR/gray arrays.

    A folder's images are taken in natural order (``frame2.png`` before ``frame10.png``) and
    must share one size and pixel type. The frames must show motion: a video of identical
    frames holds no parallax to reconstruct from.

    Raises:
        InputError: naming the folder, video or first odd image, and what is wrong.
    """
    path = Path(source)
    if path.is_dir():
        files = sorted((p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES),
                       key=lambda p: natural_key(p.name))
        if not files:
            raise InputError(path, f"no images ({', '.join(IMAGE_SUFFIXES)}) in the folder")
        frames = []
        for f in files:
            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise InputError(f, "cannot be read as an image")
            if frames and (img.shape != frames[0].shape or img.dtype != frames[0].dtype):
                raise InputError(f, f"is {_describe(img)}, but {files[0].name} is "
                                 f"{_describe(frames[0])}: the frames must share one size and type")
            frames.append(img)
    elif not path.is_file():
        raise InputError(path, "frames not found (expected a video file or an image folder)")
    else:
        frames = _read_video_cv2(path)
        if not frames:
            frames = _read_video_ffmpeg(path)
        if not frames:
            raise InputError(path, "no frames could be decoded from the video")
    _check_motion(frames, path)
    return frames


def _describe(img: np.ndarray) -> str:
    channels = 1 if img.ndim == 2 else img.shape[2]
    return f"{img.shape[1]}×{img.shape[0]} {img.dtype} with {channels} channel(s)"


def _check_motion(frames: list[np.ndarray], source) -> None:
    """InputError when every frame equals the first (within 1 gray level, codec rounding).

    Stops at the first frame that differs, usually the second: one frame's comparison.
    """
    if len(frames) < 2:
        return                              # prepare_frames reports too few frames
    first = frames[0]
    for img in frames[1:]:
        if img.shape != first.shape or cv2.absdiff(img, first).max() > 1:
            return
    raise InputError(source, f"no motion: the {len(frames)} frames are identical, "
                     "nothing to reconstruct from")


def _read_video_cv2(path: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    frames = []
    try:
        while cap.isOpened():
            ok, img = cap.read()
            if not ok:
                break
            frames.append(img)
    finally:
        cap.release()
    return frames


def _read_video_ffmpeg(path: Path) -> list[np.ndarray]:
    """Fallback reader for OpenCV builds without a video backend."""
    import imageio_ffmpeg

    try:
        reader = imageio_ffmpeg.read_frames(str(path), pix_fmt="bgr24")
        meta = next(reader)
        w, h = meta["size"]
        return [np.frombuffer(b, np.uint8).reshape(h, w, 3).copy() for b in reader]
    except (OSError, RuntimeError, StopIteration):
        return []


def processed_intrinsics(k: Intrinsics, settings: FrameSettings) -> Intrinsics:
    """Intrinsics of the field/resized frames (distortion kept: it lives in normalised coords)."""
    if settings.upper_field:
        k = k.upper_field()
    return k.scaled(*settings.scale)


def _undistort_maps(k: Intrinsics) -> tuple[np.ndarray, np.ndarray] | None:
    if k.model == "pinhole" or not any(k.dist):
        return None
    size = (k.width, k.height)
    dist = np.asarray(k.dist, dtype=np.float64)
    if k.model == "fisheye":
        return cv2.fisheye.initUndistortRectifyMap(k.K, dist, np.eye(3), k.K, size, cv2.CV_32FC1)
    return cv2.initUndistortRectifyMap(k.K, dist, None, k.K, size, cv2.CV_32FC1)


def prepare_frames(raw: list[np.ndarray] | np.ndarray, intrinsics: Intrinsics, *,
                   settings: FrameSettings = FrameSettings(), source: str = "frames") -> Frames:
    """Field, resize, undistort, grayscale and mask raw frames.

    Args:
        raw: N frames, each (H, W) gray or (H, W, 3) BGR, uint8, full resolution.
        intrinsics: of the full-resolution frame; its size must match ``raw``.
    """
    if len(raw) < 2:
        raise InputError(source, f"needs at least 2 frames for a reconstruction, got {len(raw)}")
    h0, w0 = raw[0].shape[:2]
    if (w0, h0) != (intrinsics.width, intrinsics.height):
        raise InputError(source, f"frames are {w0}×{h0} but the intrinsics are for "
                         f"{intrinsics.width}×{intrinsics.height}")
    k = processed_intrinsics(intrinsics, settings)
    maps = _undistort_maps(k)
    r = settings.specular_dilate_px
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)) if r > 0 else None
    gray = np.empty((len(raw), k.height, k.width), np.uint8)
    for i, img in enumerate(raw):
        if img.shape[:2] != (h0, w0):
            raise InputError(source, f"frame {i} is {img.shape[1]}×{img.shape[0]}, "
                             f"frame 0 is {w0}×{h0}")
        if img.dtype != np.uint8:
            img = cv2.convertScaleAbs(img, alpha=255.0 / max(float(img.max()), 1.0))
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
        if settings.upper_field:
            g = g[0::2]
        if g.shape != (k.height, k.width):
            g = cv2.resize(g, (k.width, k.height), interpolation=cv2.INTER_AREA)
        if maps is not None:
            g = cv2.remap(g, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        gray[i] = g
    specular = gray >= settings.specular_threshold
    for i in range(len(gray)):
        if np.percentile(gray[i], 99) < settings.black_level:
            raise InputError(source, f"frame {i} is black (99th percentile below "
                             f"{settings.black_level:g})")
        if specular[i].mean() > settings.max_saturated_fraction:
            raise InputError(source, f"frame {i} is saturated ({specular[i].mean():.0%} of "
                             f"pixels at or above {settings.specular_threshold:g})")
        if kernel is not None:
            specular[i] = cv2.dilate(specular[i].view(np.uint8), kernel).view(bool)
    pinhole = dataclasses.replace(k, model="pinhole", dist=())
    return Frames(gray=gray, specular=specular, intrinsics=pinhole, source=str(source))


def load_frames(source: str | Path | Frames | np.ndarray | list, intrinsics: Intrinsics, *,
                settings: FrameSettings = FrameSettings()) -> Frames:
    """Read (if a path) and prepare frames; a :class:`Frames` passes through unchanged."""
    if isinstance(source, Frames):
        return source
    if isinstance(source, (str, Path)):
        return prepare_frames(read_raw_frames(source), intrinsics, settings=settings,
                              source=str(source))
    return prepare_frames(list(source), intrinsics, settings=settings)

"""The OC sweep as the reconstruction saw it: its cameras, and its frames decoded on demand.

:func:`load_sweep` reads a result's ``recon/poses.txt`` and ``reconstruction.json`` and finds
the frames' source through :class:`colonmatch.run.folders.ResultFolder` (the recorded source,
else the case's), read only where the viewer may read. :class:`FrameReader` streams them
through the reconstruction's own steps (:class:`colonmatch.recon.frames.FrameProcessor`:
upper field, area resize, undistortion to the same K), in colour.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics

__all__ = ["FrameReader", "Sweep", "frame_image", "load_sweep"]


@dataclasses.dataclass(frozen=True)
class Sweep:
    """The OC sweep as the reconstruction saw it.

    Attributes:
        T_oc_cam: (N, 4, 4) camera → OC world of every kept frame (recon/poses.txt).
        intrinsics: pinhole intrinsics of the processed frames (field, resize, undistortion
            done): the size :func:`frame_image` returns and the renderings must have.
        indices: (N,) int64 index of each kept frame in ``source``.
        source: the video file or image folder the frames come from, or None when it is not
            found or not readable (then only the renderings can be shown).
        upper_field: whether the reconstruction kept the upper field (rows 0, 2, ...).
        scale: (sx, sy) resize after the field.
        full_intrinsics: the full-resolution intrinsics with their distortion (the case's
            intrinsics file), or None: then the frames are fielded and resized but not
            undistorted (a note says so when it matters).
        notes: what was not found or not read, and what is not shown because of it.
    """

    T_oc_cam: np.ndarray
    intrinsics: Intrinsics
    indices: np.ndarray
    source: Path | None
    upper_field: bool
    scale: tuple[float, float]
    full_intrinsics: Intrinsics | None = None
    notes: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.T_oc_cam)

    def T_ct_cam(self, T_ct_oc: np.ndarray, j: int) -> np.ndarray:
        """(4, 4) frame ``j``'s camera placed in CT by ``T_ct_oc``
        (:func:`colonmatch.transforms.registered_camera`)."""
        from colonmatch.transforms import registered_camera

        return registered_camera(T_ct_oc, self.T_oc_cam[self.check(j)])

    def check(self, j: int) -> int:
        """``j`` as an int; InputError when it is not a frame of the sweep."""
        if not 0 <= int(j) < len(self):
            raise InputError("frame", f"index {j} outside the sweep's {len(self)} frames (0–{len(self) - 1})")
        return int(j)

    def frame_settings(self):
        """The reconstruction's :class:`colonmatch.recon.frames.FrameSettings` of the scan."""
        from colonmatch.recon.frames import FrameSettings

        return FrameSettings(upper_field=self.upper_field, scale=self.scale)


def load_sweep(result) -> Sweep:
    """The sweep of a result folder (a path, a ``ResultFolder`` or a ``ResultData``:
    :func:`colonmatch.viewer.data.result_folder`).

    Reads recon/poses.txt and recon/reconstruction.json; the frames' source is the first of
    ``ResultFolder.frame_sources`` that is there and may be read (``ResultFolder.readable``).

    Raises:
        InputError: no recon/ folder, poses or reconstruction record, or a record whose frames
            do not match the poses.
    """
    from colonmatch.io.intrinsics import read_intrinsics
    from colonmatch.io.trajectory import read_tum
    from colonmatch.recon.frames import FrameProcessor
    from colonmatch.recon.record import load_recon_record
    from colonmatch.viewer.data import result_folder

    folder = result_folder(result)
    if folder.recon is None:
        raise InputError(folder.given, "no recon/ folder: no OC sweep to render from")
    notes = list(folder.notes)
    readable = folder.readable
    poses = folder.recon / "poses.txt"
    if not poses.is_file():
        raise InputError(poses, "missing: the OC cameras are needed to render from them")
    _, T_oc_cam = read_tum(poses)
    record = load_recon_record(folder.recon)
    k = record.intrinsics
    indices, upper_field, scale = _selection(record, len(T_oc_cam), folder.recon)

    source = None
    for c in folder.frame_sources(record, notes):
        if not c.exists():
            continue
        if not readable.allows(c):
            notes.append(readable.outside(c, "the real frames are not shown"))
            continue
        source = c
        break
    if source is None:
        notes.append("the frames' source is not found: only the renderings are shown")

    full = None
    kfile = folder.case_input("intrinsics")
    if kfile is not None and kfile.is_file() and readable.allows(kfile):
        try:
            full = read_intrinsics(kfile)
        except InputError as exc:
            notes.append(f"{exc}: the frames are not undistorted")
    sweep = Sweep(T_oc_cam=T_oc_cam, intrinsics=k, indices=indices, source=source,
                  upper_field=upper_field, scale=scale)
    if full is not None:
        kp = FrameProcessor(full, sweep.frame_settings()).k
        if (kp.width, kp.height) != (k.width, k.height) or not np.isclose(kp.fx, k.fx, rtol=1e-6):
            notes.append("the case's intrinsics do not give the reconstruction's: the frames "
                         "are not undistorted")
            full = None
    return dataclasses.replace(sweep, full_intrinsics=full, notes=tuple(notes))


def _selection(record, n: int, recon: Path) -> tuple[np.ndarray, bool, tuple[float, float]]:
    """(indices (n,), upper_field, scale) of the frames the reconstruction kept
    (:class:`colonmatch.recon.record.ReconRecord`: its frames record and frame settings)."""
    fs, kept = record.settings.frames, record.frames
    if kept is not None and kept.n != n:
        raise InputError(recon / "reconstruction.json",
                         f"records {kept.n} frames but poses.txt has {n} poses")
    first = kept.first_index if kept is not None else 0
    indices = first + fs.step * np.arange(n, dtype=np.int64)
    scan = kept.scan if kept is not None else "interlaced" if fs.upper_field else "progressive"
    upper_field = scan == "interlaced"
    return indices, upper_field, fs.resolved(upper_field).scale


def frame_processor(sweep: Sweep):
    """The reconstruction's :class:`colonmatch.recon.frames.FrameProcessor` of the sweep's
    full-resolution frames, or None without their intrinsics (then :func:`frame_image` fields
    and resizes only)."""
    from colonmatch.recon.frames import FrameProcessor

    if sweep.full_intrinsics is None:
        return None
    return FrameProcessor(sweep.full_intrinsics, sweep.frame_settings())


def frame_image(raw: np.ndarray, sweep: Sweep, processor=None) -> np.ndarray:
    """A raw frame as the reconstruction saw it, in colour: (H, W, 3) uint8 RGB at
    ``sweep.intrinsics``' size. A frame already at the processed size is taken as processed.

    Args:
        raw: (H, W, 3) BGR or (H, W) gray, as ``iter_raw_frames`` yields it.
        processor: :func:`frame_processor` of the sweep (made here when not given).
    """
    import cv2

    from colonmatch.io.video import to_uint8

    img = to_uint8(np.asarray(raw))
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB) if img.ndim == 2 else img[..., ::-1]
    k = sweep.intrinsics
    if img.shape[:2] == (k.height, k.width):
        return np.ascontiguousarray(img)
    processor = frame_processor(sweep) if processor is None else processor
    if processor is not None:
        return np.ascontiguousarray(processor.resample(np.ascontiguousarray(img)))
    if sweep.upper_field:           # no intrinsics to undistort with: field and resize only
        img = img[0::2]
    return cv2.resize(np.ascontiguousarray(img), (k.width, k.height), interpolation=cv2.INTER_AREA)


class FrameReader:
    """The processed frames of a sweep by their position ``j``, decoded on demand.

    A video is streamed forward (``iter_raw_frames``): a request at or after the stream's
    position continues it, one before restarts it there, so a slider moved forward decodes
    each frame once. The last ``cache_frames`` processed frames are kept (an LRU; 960×270 RGB
    is 0.8 MB). Safe to call from several threads (one decode at a time).
    """

    def __init__(self, sweep: Sweep, *, cache_frames: int = 64):
        if sweep.source is None:
            raise InputError("frames", "the sweep has no frame source: " + "; ".join(sweep.notes))
        self.sweep = sweep
        self.cache_frames = max(1, int(cache_frames))
        self._processor = frame_processor(sweep)
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._stream = None
        self._next_j = 0            # the stream's next kept frame
        self._lock = threading.Lock()

    def __call__(self, j: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of frame ``j`` (:func:`frame_image`)."""
        j = self.sweep.check(j)
        with self._lock:
            if j in self._cache:
                self._cache.move_to_end(j)
                return self._cache[j]
            if self._stream is None or j < self._next_j:
                self._open(j)
            while True:
                try:
                    f = next(self._stream)
                except StopIteration:
                    self._stream = None
                    raise InputError(self.sweep.source, f"ends before frame {self.sweep.indices[j]}"
                                     " that the reconstruction used") from None
                at = self._next_j
                self._next_j += 1
                if f.index != self.sweep.indices[at]:
                    raise InputError(self.sweep.source, f"frame {f.index} where the "
                                     f"reconstruction had {self.sweep.indices[at]}")
                img = self._put(at, frame_image(f.image, self.sweep, self._processor))
                if at == j:
                    return img

    def _open(self, j: int) -> None:
        from colonmatch.io.video import iter_raw_frames

        step = int(self.sweep.indices[1] - self.sweep.indices[0]) if len(self.sweep) > 1 else 1
        self._stream = iter_raw_frames(self.sweep.source, start=int(self.sweep.indices[j]),
                                       step=step)
        self._next_j = j

    def _put(self, j: int, img: np.ndarray) -> np.ndarray:
        self._cache[j] = img
        self._cache.move_to_end(j)
        while len(self._cache) > self.cache_frames:
            self._cache.popitem(last=False)
        return img

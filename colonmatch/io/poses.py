"""Given camera poses: one pose per video frame from a tracker's trajectory or a COLMAP model.

Two sources (:class:`PoseSource`), resolved by :func:`poses_for_frames`:

- a TUM file (``timestamp tx ty tz qx qy qz qw``, :mod:`colonmatch.io.trajectory`): an EM
  tracker, a SLAM system, ground truth. Its poses are the tracked sensor's, ``T_world_sensor``
  in ``units``; with a hand-eye transform ``T_sensor_cam`` the camera's are
  ``T_world_cam = T_world_sensor @ T_sensor_cam``; without one the rows are the camera's.
  Metric (mm after ``units``).
- a COLMAP sparse model (:mod:`colonmatch.io.colmap`): camera poses in an arbitrary scale.

Hand-eye convention: ``T_sensor_cam`` is the camera's pose in the sensor's frame, so it maps
camera coordinates to sensor coordinates, ``x_sensor = T_sensor_cam @ x_cam``; its rotation
columns are the camera's x, y, z axes written in the sensor's frame, and its translation is
the camera centre in the sensor's frame, in mm (whatever the trajectory's ``units``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics
from colonmatch.io.pose_checks import (
    check_hand_eye,
    check_pose_scale,
)
from colonmatch.io.trajectory import TIME_TOL_S, interpolate_poses, read_tum

PoseFormat = Literal["tum", "colmap", "auto"]
PoseUnits = Literal["mm", "m"]
MM_PER_UNIT = {"mm": 1.0, "m": 1000.0}


@dataclasses.dataclass(frozen=True)
class PoseSource:
    """Where given poses come from and how to read them.

    Attributes:
        path: a TUM file, or a COLMAP model folder (or its images.txt / images.bin).
        format: "tum", "colmap", or "auto" (a folder or images.txt/.bin: COLMAP; else TUM).
        units: the TUM file's length unit ("m" is scaled to mm). COLMAP has none.
        T_sensor_cam: 4×4 hand-eye transform, the camera's pose in the tracked sensor's frame
            (module docstring), translation in mm; None: the TUM poses are the camera's.
            Stored as nested tuples; :attr:`T_sensor_cam_matrix` gives the array.
        max_gap_s: the longest interval between two trajectory samples that a frame time may
            be interpolated in (a longer one is a lost sensor, not motion to guess).
        time_offset_s: sensor clock − video clock: frame time t is trajectory time
            t + time_offset_s.
        max_missing_frames: COLMAP: the longest run of frames missing from the model that is
            filled by interpolating between its registered neighbours.
        frame_number_start: COLMAP: the number in the image name of frame 0; None: found from
            the names (:func:`colonmatch.io.colmap.frames_of_images`).
    """

    path: str | Path
    format: PoseFormat = "auto"
    units: PoseUnits = "mm"
    T_sensor_cam: tuple[tuple[float, ...], ...] | None = None
    max_gap_s: float = 0.1
    time_offset_s: float = 0.0
    max_missing_frames: int = 2
    frame_number_start: int | None = None

    def __post_init__(self) -> None:
        from numbers import Integral, Real

        if self.format not in ("tum", "colmap", "auto"):
            raise InputError("format", f"unknown pose format {self.format!r}; valid: tum, "
                             "colmap, auto")
        if self.units not in MM_PER_UNIT:
            raise InputError("units", f"unknown unit {self.units!r}; valid: mm, m")
        for name in ("max_gap_s", "time_offset_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, Real) or not math.isfinite(v):
                raise InputError(name, f"must be a finite number of seconds, got {v!r}")
        if not self.max_gap_s > 0:
            raise InputError("max_gap_s", f"must be > 0 s, got {self.max_gap_s!r}")
        for name in ("max_missing_frames", "frame_number_start"):
            v = getattr(self, name)
            if v is None and name == "frame_number_start":
                continue
            if isinstance(v, bool) or not isinstance(v, Integral) or v < 0:
                raise InputError(name, f"must be a whole number >= 0, got {v!r}")
        if self.T_sensor_cam is not None:
            T = check_hand_eye(self.T_sensor_cam, source="T_sensor_cam")
            object.__setattr__(self, "T_sensor_cam", tuple(tuple(map(float, r)) for r in T))

    @property
    def T_sensor_cam_matrix(self) -> np.ndarray | None:
        """(4, 4) float64 hand-eye transform, or None."""
        return None if self.T_sensor_cam is None else np.array(self.T_sensor_cam)

    def resolved_format(self) -> Literal["tum", "colmap"]:
        if self.format != "auto":
            return self.format
        p = Path(self.path)
        return "colmap" if p.is_dir() or p.name in ("images.txt", "images.bin") else "tum"


@dataclasses.dataclass(frozen=True, eq=False)
class FramePoses:
    """One camera pose per frame, and how it was obtained.

    Attributes:
        T_world_cam: (N, 4, 4) camera-to-world poses, mm when ``metric``.
        times_s: (N,) the pose's time: the frame times (video clock) when interpolated, the
            source's own timestamps when taken one per frame (frame indices for a COLMAP model
            of frames without times). What ``reconstruct`` writes to poses.txt.
        max_interp_gap_s: the longest interval between the two samples a frame was
            interpolated in (0: every frame fell on a sample; NaN: a COLMAP gap between frames
            without times).
        source: the pose file or model, as given (record it through
            :func:`colonmatch.io.paths.recorded_path`).
        how: "one per frame" (row i is frame i) or "interpolated" (to the frame times; COLMAP:
            frames missing from the model filled between their neighbours).
        metric: True for a TUM trajectory (mm); False for COLMAP (scale to be estimated).
        format: "tum" or "colmap".
        intrinsics: COLMAP's camera, of the images COLMAP was given, when all frames share
            one; else None.
        filled_frames: COLMAP: frames absent from the model, interpolated.
    """

    T_world_cam: np.ndarray
    times_s: np.ndarray
    max_interp_gap_s: float
    source: str
    how: Literal["one per frame", "interpolated"]
    metric: bool
    format: Literal["tum", "colmap"]
    intrinsics: Intrinsics | None = None
    filled_frames: tuple[int, ...] = ()


def poses_for_frames(source: PoseSource | str | Path, frame_times_s: np.ndarray | None, *,
                     n_frames: int, frame_indices: np.ndarray | None = None,
                     frame_names: Sequence[str] | None = None) -> FramePoses:
    """The camera pose of every frame from a TUM trajectory or a COLMAP model.

    TUM rule. Let the file hold n rows and the frames (N of them) have the times
    ``frame_times_s`` (video clock; trajectory time = frame time + ``time_offset_s``):

    - n == N and the timestamps are not times of these frames: the frames have no times
      (None or NaN: an image folder), or the timestamps are the frame indices 0, 1, 2, ...
      (``frame_indices``: what ``reconstruct`` writes without a clock), or their span does
      not cover the frame
      times: row i is frame i ("one per frame"), as before.
    - otherwise the trajectory is interpolated to the frame times (lerp / slerp,
      :func:`colonmatch.io.trajectory.interpolate_poses`); a frame time outside the span or in
      a gap longer than ``max_gap_s`` is an InputError ("interpolated"). A file of one row per
      frame at the frame times comes back unchanged this way.
    - n != N and no frame times: InputError.

    The hand-eye transform, when given, is applied after the interpolation (the sensor moves
    between its samples; the camera rides on it).

    COLMAP rule: images are matched to frames by name
    (:func:`colonmatch.io.colmap.frames_of_images`); frames missing from the model are filled
    by interpolation between their registered neighbours (in frame time when known, else in
    frame index) when a run is at most ``max_missing_frames`` long; frames before the first or
    after the last registered image, or a longer run, are an InputError.

    Args:
        source: a :class:`PoseSource` (a path: ``PoseSource(path)``).
        frame_times_s: (N,) time of each frame in seconds (video clock), or None / NaN when
            unknown.
        n_frames: N.
        frame_indices: (N,) each frame's index in its source (video or folder), when the
            frames are a part of it (``--start``); default 0..N-1. COLMAP image numbers and
            index timestamps refer to these.
        frame_names: the frames' file names in frame order (an image folder), for COLMAP;
            images of other files are left out.

    Raises:
        InputError: naming the file (and the frame, line or gap) on any inconsistency.
    """
    src = source if isinstance(source, PoseSource) else PoseSource(source)
    times = None if frame_times_s is None else np.asarray(frame_times_s, dtype=np.float64)
    if times is not None and times.shape != (n_frames,):
        raise ValueError(f"frame_times_s has shape {times.shape}, expected ({n_frames},)")
    indices = np.arange(n_frames) if frame_indices is None else np.asarray(frame_indices)
    if indices.shape != (n_frames,):
        raise ValueError(f"frame_indices has shape {indices.shape}, expected ({n_frames},)")
    known = times is not None and bool(np.all(np.isfinite(times)))
    if src.resolved_format() == "colmap":
        return _colmap_poses(src, times if known else None, n_frames, frame_indices,
                             frame_names)
    return _tum_poses(src, times if known else None, n_frames, indices)


def _tum_poses(src: PoseSource, times: np.ndarray | None, n_frames: int,
               indices: np.ndarray) -> FramePoses:
    stamps, T_world_sensor = _read_tum_mm(src)
    n = len(stamps)
    as_indices = n == n_frames and bool(np.all(np.abs(stamps - indices) <= TIME_TOL_S))
    q = None if times is None else times + src.time_offset_s
    covers = q is not None and bool(q.min() >= stamps[0] - TIME_TOL_S
                                    and q.max() <= stamps[-1] + TIME_TOL_S)
    if n == n_frames and (q is None or as_indices or not covers):
        T, out_times, gap, how = T_world_sensor, stamps, 0.0, "one per frame"
    elif q is None:
        raise InputError(src.path, f"{n} poses for {n_frames} frames, and the frames have no "
                         "times (an image folder has no clock): give one pose per frame, in "
                         "frame order, or frames with times (a video)")
    else:
        T, gaps = interpolate_poses(stamps, T_world_sensor, q, max_gap_s=src.max_gap_s,
                                    source=src.path)
        out_times, gap, how = times, float(gaps.max()), "interpolated"
    if src.T_sensor_cam is not None:
        T = T @ src.T_sensor_cam_matrix
    return FramePoses(T_world_cam=T, times_s=np.asarray(out_times, dtype=np.float64),
                      max_interp_gap_s=gap, source=str(src.path), how=how, metric=True,
                      format="tum")


def check_pose_file(source: PoseSource | str | Path) -> None:
    """Read the given poses alone, before any work on the frames: a TUM file whose scale no
    colonoscope has (:func:`check_pose_scale`), or a model that cannot be read, is an
    InputError here rather than after the CT and the frames."""
    src = source if isinstance(source, PoseSource) else PoseSource(source)
    if src.resolved_format() == "colmap":
        from colonmatch.io.colmap import read_colmap_model

        read_colmap_model(src.path)
    else:
        _read_tum_mm(src)


def _read_tum_mm(src: PoseSource) -> tuple[np.ndarray, np.ndarray]:
    """The TUM file's timestamps and poses, in mm, their scale checked."""
    stamps, T = read_tum(src.path)
    T[:, :3, 3] *= MM_PER_UNIT[src.units]
    check_pose_scale(T, source=src.path, units=src.units)
    return stamps, T


def _colmap_poses(src: PoseSource, times: np.ndarray | None, n_frames: int,
                  frame_indices: np.ndarray | None,
                  frame_names: Sequence[str] | None) -> FramePoses:
    from colonmatch.io.colmap import camera_intrinsics, frames_of_images, read_colmap_model

    for name, given in (("T_sensor_cam", src.T_sensor_cam is not None),
                        ("units", src.units != "mm"), ("time_offset_s", src.time_offset_s != 0)):
        if given:
            raise InputError(name, f"does not apply to a COLMAP model ({src.path}): it holds "
                             "camera poses of named frames, without unit or clock")
    model = read_colmap_model(src.path)
    idx = frames_of_images(model.names, n_frames, source=model.source, frame_names=frame_names,
                           frame_indices=frame_indices,
                           frame_number_start=src.frame_number_start)
    ours = np.flatnonzero(idx >= 0)                     # images of other frames left out
    order = ours[np.argsort(idx[ours])]
    idx, T_reg, cam_ids = idx[order], model.T_world_cam[order], model.camera_ids[order]
    # Interpolate in frame time when the frames have increasing times, else in frame index.
    timed = times is not None and bool(np.all(np.diff(times) > 0))
    t = times if timed else np.arange(n_frames, dtype=np.float64)
    filled = np.setdiff1d(np.arange(n_frames), idx)
    if len(filled):
        if filled[0] < idx[0] or filled[-1] > idx[-1]:
            end = filled[0] if filled[0] < idx[0] else filled[-1]
            raise InputError(model.source, f"frame {end} is not in the model and lies "
                             f"{'before the first' if end < idx[0] else 'after the last'} "
                             f"registered frame ({idx[0]}-{idx[-1]} registered of "
                             f"{n_frames}): no extrapolation")
        runs = np.diff(idx) - 1
        worst = int(np.argmax(runs))
        if runs[worst] > src.max_missing_frames:
            a, b = idx[worst], idx[worst + 1]
            raise InputError(model.source, f"frames {a + 1}-{b - 1} ({runs[worst]} frames) are "
                             f"not in the model, more than max_missing_frames "
                             f"({src.max_missing_frames}) in a row: too long to interpolate")
        T, _ = interpolate_poses(t[idx], T_reg, t, max_gap_s=math.inf, source=model.source)
        T[idx] = T_reg
        holes = runs > 0
        gap = float(np.max((t[idx[1:]] - t[idx[:-1]])[holes])) if timed else float("nan")
    else:
        T, gap = T_reg, 0.0
    cams = sorted(set(cam_ids.tolist()))
    k = camera_intrinsics(model.cameras[cams[0]], source=model.source) \
        if len(cams) == 1 and model.cameras else None
    return FramePoses(T_world_cam=T, times_s=t.copy(), max_interp_gap_s=gap,
                      source=str(src.path), how="interpolated" if len(filled) else
                      "one per frame", metric=False, format="colmap", intrinsics=k,
                      filled_frames=tuple(int(f) for f in filled))


def read_T_sensor_cam(path: str | Path) -> np.ndarray:
    """Read a hand-eye transform ``T_sensor_cam`` (module docstring), translation in mm.

    Accepted files: JSON ``{"T_sensor_cam": [[r00, r01, r02, tx], ..., [0, 0, 0, 1]]}``, or
    text holding 16 numbers, row-major (4 rows of 4, or one line; spaces or commas; ``#``
    comments).

    Returns:
        (4, 4) float64, rigid (:func:`check_rigid`).

    Raises:
        InputError: naming the file: missing, unreadable, not 16 numbers, not rigid.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "hand-eye transform file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(path, "not a text file (a 4x4 matrix or JSON {\"T_sensor_cam\": ...})"
                         ) from None
    if path.suffix.lower() == ".json" or text.lstrip().startswith("{"):
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(path, f"not valid JSON ({exc})") from None
        if not isinstance(d, dict) or "T_sensor_cam" not in d:
            keys = ", ".join(map(repr, d)) if isinstance(d, dict) else type(d).__name__
            raise InputError(path, f"expected {{\"T_sensor_cam\": 4x4}} (the camera's pose in "
                             f"the sensor's frame: x_sensor = T_sensor_cam · x_cam), got "
                             f"{keys}; a T_cam_sensor is its inverse: invert it first")
        return check_hand_eye(d["T_sensor_cam"], source=path)
    values = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].replace(",", " ").split()
        try:
            values += [float(v) for v in line]
        except ValueError:
            raise InputError(path, f"line {lineno}: not a number") from None
    if len(values) != 16:
        raise InputError(path, f"expected 16 numbers (a 4x4 matrix, row-major), got "
                         f"{len(values)}")
    return check_hand_eye(np.reshape(values, (4, 4)), source=path)

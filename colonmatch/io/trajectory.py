"""TUM trajectories: ``timestamp tx ty tz qx qy qz qw`` a line (T_world_cam), and their
interpolation to other times (a tracker's samples to the video's frame times)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.transforms import T_from_tq, tq_from_T


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file; every line is checked.

    Each line must hold 8 finite numbers, timestamps must increase strictly (a repeated or
    reversed one is a merged or shuffled file, not a frame to drop), and each quaternion
    must have unit length (within 1e-3: 4-decimal files pass, a zero or unnormalised
    quaternion does not).

    Returns:
        timestamps_s: (N,) seconds.
        T_world_cam: (N, 4, 4) camera-to-world poses.

    Raises:
        InputError: naming the file and the line.
    """
    path = Path(path)
    if path.is_dir():
        if any((path / n).is_file() for n in ("images.txt", "images.bin")):
            raise InputError(path, "is a COLMAP model folder, not a TUM trajectory file: give "
                             "--poses-format colmap (or auto)")
        raise InputError(path, "is a folder, not a TUM trajectory file ('timestamp tx ty tz qx "
                         "qy qz qw' lines)")
    if not path.is_file():
        raise InputError(path, "trajectory file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(path, "not a text file (TUM: 'timestamp tx ty tz qx qy qz qw' lines)") from None
    rows, linenos = [], []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise InputError(path, f"line {lineno}: expected 8 values "
                             f"'timestamp tx ty tz qx qy qz qw', got {len(parts)}")
        try:
            row = [float(p) for p in parts]
        except ValueError:
            raise InputError(path, f"line {lineno}: not a number") from None
        if not all(np.isfinite(row)):
            raise InputError(path, f"line {lineno}: holds NaN or infinite values")
        norm = float(np.linalg.norm(row[4:8]))
        if abs(norm - 1.0) > 1e-3:
            raise InputError(path, f"line {lineno}: quaternion qx qy qz qw has length {norm:.6g}, "
                             "not 1")
        if rows and not row[0] > rows[-1][0]:
            raise InputError(path, f"line {lineno}: timestamp {parts[0]} is not after the "
                             f"previous one ({rows[-1][0]:.9g}, line {linenos[-1]}); timestamps "
                             "must increase")
        rows.append(row)
        linenos.append(lineno)
    if not rows:
        raise InputError(path, "trajectory is empty")
    a = np.asarray(rows)
    T = np.stack([T_from_tq(r[1:4], r[4:8]) for r in a])
    return a[:, 0], T


def write_tum(path: str | Path, timestamps_s: np.ndarray, T_world_cam: np.ndarray, *,
              what: str = "T_world_cam, mm") -> None:
    """Write a TUM file; ``what`` (the header's note) says whose poses and in which unit."""
    lines = [f"# timestamp tx ty tz qx qy qz qw  ({what})"]
    for t, T in zip(timestamps_s, T_world_cam, strict=True):
        tvec, q = tq_from_T(T)
        lines.append(f"{t:.6f} " + " ".join(f"{v:.9g}" for v in (*tvec, *q)))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


# Frame times within this of a sample count as the sample: write_tum keeps 6 decimals and a
# container's timestamps are rounded to its time base, so "the same instant" differs by < 1 µs.
TIME_TOL_S = 1e-6


def interpolate_poses(timestamps_s: np.ndarray, T_world_x: np.ndarray, query_times_s: np.ndarray,
                      *, max_gap_s: float, source: str | Path,
                      what: str = "frame") -> tuple[np.ndarray, np.ndarray]:
    """Poses of a timestamped trajectory at other times: translation lerp, rotation slerp.

    Each query time is placed between the two samples around it; the pose moves along the
    straight line between their positions and the shortest rotation between their
    orientations (slerp), both at the same fraction of the interval. A query within
    :data:`TIME_TOL_S` of a sample takes that sample (exactly). No extrapolation: a time
    outside the samples' span, or inside an interval longer than ``max_gap_s`` (the tracker
    lost the sensor there), is refused.

    Args:
        timestamps_s: (N,) strictly increasing sample times.
        T_world_x: (N, 4, 4) rigid poses at those times (x: the tracked sensor or camera).
        query_times_s: (M,) times wanted, in the samples' clock; query i is ``what`` i.
        max_gap_s: longest interval between two samples to interpolate across.
        source: the trajectory's name, for the error.
        what: what a query is, for the error ("frame").

    Returns:
        T_world_x at the query times, (M, 4, 4); and (M,) the length in seconds of the
        interval each was interpolated in (0 where it took a sample).

    Raises:
        InputError: naming ``source``, the query (``what`` and index, its time) and the gap.
    """
    from scipy.spatial.transform import Rotation, Slerp

    t = np.asarray(timestamps_s, dtype=np.float64)
    T = np.asarray(T_world_x, dtype=np.float64)
    q = np.asarray(query_times_s, dtype=np.float64)
    if not np.all(np.isfinite(q)):
        i = int(np.flatnonzero(~np.isfinite(q))[0])
        raise InputError(source, f"{what} {i} has no time (NaN): cannot interpolate to it")
    lo_t, hi_t = t[0] - TIME_TOL_S, t[-1] + TIME_TOL_S
    outside = np.flatnonzero((q < lo_t) | (q > hi_t))
    if len(outside):
        i = int(outside[0])
        side = "before the first" if q[i] < lo_t else "after the last"
        raise InputError(source, f"{what} {i} at t = {q[i]:.6f} s lies {side} sample "
                         f"(samples span {t[0]:.6f}-{t[-1]:.6f} s; {len(outside)} of {len(q)} "
                         f"{what}s outside); no extrapolation. Check the time offset between "
                         "the two clocks")
    # Interval k holds [t[k], t[k+1]]; a query on a sample is snapped to it.
    k = np.clip(np.searchsorted(t, q, side="right") - 1, 0, max(len(t) - 2, 0))
    if len(t) == 1:
        return np.repeat(T[:1], len(q), axis=0), np.zeros(len(q))
    near = _nearest_sorted(t, q)
    on_sample = np.abs(t[near] - q) <= TIME_TOL_S
    gap = np.where(on_sample, 0.0, t[k + 1] - t[k])
    too_long = np.flatnonzero(gap > max_gap_s)
    if len(too_long):
        i = int(too_long[0])
        raise InputError(source, f"{what} {i} at t = {q[i]:.6f} s falls in a gap of "
                         f"{gap[i]:.6f} s between samples at {t[k[i]]:.6f} and "
                         f"{t[k[i] + 1]:.6f} s, longer than the maximum gap {max_gap_s:g} s "
                         f"({len(too_long)} of {len(q)} {what}s in such gaps)")
    alpha = np.clip((q - t[k]) / (t[k + 1] - t[k]), 0.0, 1.0)
    out = np.tile(np.eye(4), (len(q), 1, 1))
    out[:, :3, 3] = (1 - alpha)[:, None] * T[k, :3, 3] + alpha[:, None] * T[k + 1, :3, 3]
    out[:, :3, :3] = Slerp(t, Rotation.from_matrix(T[:, :3, :3]))(
        np.clip(q, t[0], t[-1])).as_matrix()
    out[on_sample] = T[near[on_sample]]               # exact, not a round trip via quaternions
    return out, gap


def _nearest_sorted(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Index of the nearest of sorted ``t`` to each ``q``."""
    j = np.clip(np.searchsorted(t, q), 1, len(t) - 1)
    return np.where(np.abs(t[j - 1] - q) <= np.abs(t[j] - q), j - 1, j)

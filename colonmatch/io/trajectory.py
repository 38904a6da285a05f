"""TUM trajectories: one line a frame, ``timestamp tx ty tz qx qy qz qw`` (T_world_cam)."""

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
    if not path.is_file():
        raise InputError(path, "trajectory file not found")
    try:
        text = path.read_text()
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


def write_tum(path: str | Path, timestamps_s: np.ndarray, T_world_cam: np.ndarray) -> None:
    lines = ["# timestamp tx ty tz qx qy qz qw  (T_world_cam, mm)"]
    for t, T in zip(timestamps_s, T_world_cam, strict=True):
        tvec, q = tq_from_T(T)
        lines.append(f"{t:.6f} " + " ".join(f"{v:.9g}" for v in (*tvec, *q)))
    Path(path).write_text("\n".join(lines) + "\n")

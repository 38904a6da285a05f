"""TUM trajectories: one line a frame, ``timestamp tx ty tz qx qy qz qw`` (T_world_cam)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.transforms import T_from_tq, tq_from_T


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file.

    Returns:
        timestamps_s: (N,) seconds.
        T_world_cam: (N, 4, 4) camera-to-world poses.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "trajectory file not found")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise InputError(path, f"line {lineno}: expected 8 values "
                             f"'timestamp tx ty tz qx qy qz qw', got {len(parts)}")
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise InputError(path, f"line {lineno}: not a number") from None
    if not rows:
        raise InputError(path, "trajectory is empty")
    a = np.asarray(rows)
    if not np.all(np.isfinite(a)):
        raise InputError(path, "trajectory holds NaN or infinite values")
    q = a[:, 4:8]
    if np.any(np.abs(np.linalg.norm(q, axis=1) - 1.0) > 1e-3):
        raise InputError(path, "quaternions are not unit length")
    T = np.stack([T_from_tq(r[1:4], r[4:8]) for r in a])
    return a[:, 0], T


def write_tum(path: str | Path, timestamps_s: np.ndarray, T_world_cam: np.ndarray) -> None:
    lines = ["# timestamp tx ty tz qx qy qz qw  (T_world_cam, mm)"]
    for t, T in zip(timestamps_s, T_world_cam, strict=True):
        tvec, q = tq_from_T(T)
        lines.append(f"{t:.6f} " + " ".join(f"{v:.9g}" for v in (*tvec, *q)))
    Path(path).write_text("\n".join(lines) + "\n")

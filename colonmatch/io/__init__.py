"""Readers and writers for the formats of docs/formats.md (CT, intrinsics, TUM trajectories)."""

from colonmatch.io.atomic import atomic_dir, atomic_path
from colonmatch.io.intrinsics import Intrinsics, read_intrinsics, write_intrinsics
from colonmatch.io.trajectory import read_tum, write_tum

__all__ = [
    "Intrinsics",
    "atomic_dir",
    "atomic_path",
    "read_intrinsics",
    "read_tum",
    "write_intrinsics",
    "write_tum",
]

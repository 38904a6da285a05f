"""An OC point cloud in: read from a file (:func:`read_cloud`) and checked (:func:`validate_cloud`).

The cloud the scoring stage registers comes from a reconstruction or from the user (any frame
and scale, PLY, PCD, XYZ); both the σ table and the Slicer exports read it through here, so
a broken cloud is the same :class:`InputError` for each.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from colonmatch.errors import InputError

# The largest coordinate a cloud may hold, in its own units: 10 km in mm, far beyond any
# reconstruction (a tracked cloud's free scale is near 1), and small enough that squared
# distances and the SVD stay finite in float64 (1e39 overflowed to a LinAlgError).
MAX_COORDINATE = 1e7
MIN_CLOUD_POINTS = 10


def read_cloud(path: str | Path):
    """An OC cloud file as an Open3D PointCloud: PLY through :func:`colonmatch.io.ply.read_ply`
    (truncation is an error), other formats (.pcd, .xyz, .pts) through Open3D."""
    import open3d as o3d

    from colonmatch.io.ply import read_ply, to_point_cloud

    path = Path(path)
    if path.is_dir():
        raise InputError(path, "is a folder, not a point-cloud file (.ply, .pcd, .xyz)")
    if not path.is_file():
        raise InputError(path, "no such file")
    if path.suffix.lower() == ".ply":
        return to_point_cloud(read_ply(path))
    pcd = o3d.io.read_point_cloud(str(path))
    if len(pcd.points) == 0:
        raise InputError(path, "no points read (empty or not a point cloud)")
    return pcd


def validate_cloud(points, normals=None, *, source: str = "cloud") -> tuple[np.ndarray,
                                                                              np.ndarray | None]:
    """(M, 3) float points (and (M, 3) normals, or None when absent or not finite) from an
    array or an Open3D PointCloud.

    Raises:
        InputError: naming ``source``, for a cloud no registration can use: not (N, 3), NaN
            or inf, beyond :data:`MAX_COORDINATE`, fewer than :data:`MIN_CLOUD_POINTS`
            (distinct) points, or collinear.
    """
    if hasattr(points, "points"):     # open3d.geometry.PointCloud
        pcd = points
        points = np.asarray(pcd.points)
        if normals is None and pcd.has_normals():
            normals = np.asarray(pcd.normals)
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(source, f"expected (N, 3) points, got shape {P.shape}")
    if len(P) == 0:
        raise InputError(source, "the cloud is empty")
    if not np.isfinite(P).all():
        raise InputError(source, f"{int((~np.isfinite(P).all(1)).sum())} points hold NaN or inf")
    big = np.abs(P).max(1) > MAX_COORDINATE
    if big.any():
        raise InputError(source, f"{int(big.sum())} point(s) lie beyond {MAX_COORDINATE:g} from the "
                         f"origin (first: point {int(np.argmax(big))}): broken coordinates")
    if len(P) < MIN_CLOUD_POINTS:
        raise InputError(source, f"only {len(P)} points; registration needs at least "
                         f"{MIN_CLOUD_POINTS}")
    n_distinct = len(np.unique(P, axis=0))
    if n_distinct < MIN_CLOUD_POINTS:
        raise InputError(source, f"only {n_distinct} distinct points among {len(P)}; "
                         f"registration needs at least {MIN_CLOUD_POINTS}")
    sv = np.linalg.svd(P - P.mean(0), compute_uv=False)
    if sv[1] <= 1e-6 * max(sv[0], 1e-300):
        raise InputError(source, "the points are collinear (or all equal): no surface to match")
    if normals is not None:
        normals = np.asarray(normals, float)
        if normals.shape != P.shape or not np.isfinite(normals).all():
            normals = None
    return P, normals

"""Depth maps → one Open3D point cloud in the world frame of the poses.

Steps: a consistency check between neighbouring depth maps (a depth survives when it
reprojects onto agreeing depths in enough neighbours), back-projection to the world,
voxel down-sampling, statistical outlier removal, normals oriented toward the cameras.

The k-NN steps (outlier removal, normals) are nine tenths of the time; they give Open3D's
results bit for bit, on the points reordered cell by cell for the cache.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import open3d as o3d


@dataclasses.dataclass(frozen=True)
class FusionSettings:
    """Fusion settings. Lengths relative to the median depth, so that they hold in mm
    (poses with scale) and in the arbitrary unit of monocular tracking alike.

    Attributes:
        n_neighbours: depth maps on each side checked for consistency.
        min_consistent: neighbours that must agree (capped by those available).
        rel_depth_tol: agreement tolerance, |Δz| / z.
        voxel_rel: voxel size as a fraction of the median depth.
        outlier_neighbours, outlier_std: Open3D statistical outlier removal.
        normal_neighbours: k of the k-NN normal estimation.
    """

    n_neighbours: int = 2
    min_consistent: int = 1
    rel_depth_tol: float = 0.02
    voxel_rel: float = 0.005
    outlier_neighbours: int = 20
    outlier_std: float = 2.0
    normal_neighbours: int = 30


@dataclasses.dataclass(frozen=True)
class FusionResult:
    """Attributes: cloud (normals toward the cameras), voxel_size, points kept per map."""

    cloud: o3d.geometry.PointCloud
    voxel_size: float
    n_consistent: tuple[int, ...]


def backproject(depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (M, 3) of the finite pixels and their flat indices (M,)."""
    h, w = depth.shape
    idx = np.flatnonzero(np.isfinite(depth))
    v, u = np.divmod(idx, w)
    z = depth.ravel()[idx].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    return np.column_stack([x, y, z]), idx


def consistency_counts(depths: Sequence[np.ndarray], T_world_cam: np.ndarray, K: np.ndarray, *,
                       n_neighbours: int, rel_depth_tol: float) -> list[np.ndarray]:
    """For each map, (H, W) count of neighbouring maps whose depth agrees at the reprojection."""
    out = []
    T_cam_world = np.linalg.inv(T_world_cam)     # per view, not per pair
    for j, dj in enumerate(depths):
        h, w = dj.shape
        count = np.zeros(h * w, np.int16)
        X_cam, idx = backproject(dj, K)
        X_w = X_cam @ T_world_cam[j][:3, :3].T + T_world_cam[j][:3, 3]
        for m in range(max(0, j - n_neighbours), min(len(depths), j + n_neighbours + 1)):
            if m == j:
                continue
            Xm = X_w @ T_cam_world[m][:3, :3].T + T_cam_world[m][:3, 3]
            z = Xm[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                u = np.rint(K[0, 0] * Xm[:, 0] / z + K[0, 2])
                v = np.rint(K[1, 1] * Xm[:, 1] / z + K[1, 2])
            inside = (z > 0) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
            zm = np.full(len(z), np.nan)
            zm[inside] = depths[m][v[inside].astype(int), u[inside].astype(int)]
            with np.errstate(invalid="ignore"):
                agree = np.abs(zm - z) <= rel_depth_tol * z
            count[idx[agree]] += 1
        out.append(count.reshape(h, w))
    return out


def fuse_depth_maps(depths: Sequence[np.ndarray], T_world_cam: np.ndarray, K: np.ndarray, *,
                    settings: FusionSettings = FusionSettings(), seed: int = 0) -> FusionResult:
    """Fuse depth maps (each (H, W), NaN = none) taken at ``T_world_cam`` (M, 4, 4).

    The result's normals point toward the nearest reference camera, i.e. into the lumen.
    No step is random: ``seed`` is kept for the callers (Open3D's outlier removal, which this
    reproduces, never drew from its seeded generator either).
    """
    T_world_cam = np.asarray(T_world_cam, dtype=np.float64)
    counts = consistency_counts(depths, T_world_cam, K, n_neighbours=settings.n_neighbours,
                                rel_depth_tol=settings.rel_depth_tol)
    points, kept = [], []
    for j, (d, c) in enumerate(zip(depths, counts, strict=True)):
        available = min(j, settings.n_neighbours) + min(len(depths) - 1 - j,
                                                        settings.n_neighbours)
        need = min(settings.min_consistent, available)
        d_ok = np.where(c >= need, d, np.nan)
        X_cam, _ = backproject(d_ok, K)
        points.append(X_cam @ T_world_cam[j][:3, :3].T + T_world_cam[j][:3, 3])
        kept.append(len(X_cam))
    pts = np.concatenate(points) if points else np.zeros((0, 3))
    finite = [d[np.isfinite(d)] for d in depths]
    median_depth = float(np.median(np.concatenate(finite))) if pts.size else 1.0
    voxel = settings.voxel_rel * median_depth
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if len(pts) == 0:
        return FusionResult(cloud=cloud, voxel_size=voxel, n_consistent=tuple(kept))
    P = np.asarray(cloud.voxel_down_sample(voxel).points)
    # The k-NN steps below run on the points in a cache-friendly order (Open3D's voxel
    # output is in hash order: twice the time), and their results are put back in order.
    order = _locality_order(P, 8 * voxel)
    if len(P) > settings.outlier_neighbours:
        inlier = statistical_inliers(P, settings.outlier_neighbours, settings.outlier_std,
                                     order=order)
        P = P[inlier]
        order = np.argsort(np.argsort(order)[inlier], kind="stable")   # same order, kept only
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    if len(P) >= 3:
        cloud.normals = o3d.utility.Vector3dVector(
            _knn_normals(P, settings.normal_neighbours, order=order))
        _orient_toward_cameras(cloud, T_world_cam[:, :3, 3])
    return FusionResult(cloud=cloud, voxel_size=voxel, n_consistent=tuple(kept))


def _locality_order(P: np.ndarray, cell: float) -> np.ndarray:
    """A permutation of the points (N, 3) that lists them cell by cell (cubes of ``cell``)."""
    key = np.floor((P - P.min(axis=0)) / cell).astype(np.int64)
    return np.lexsort(key.T[::-1])


def statistical_inliers(P: np.ndarray, k: int, std_ratio: float, *,
                        order: np.ndarray | None = None) -> np.ndarray:
    """Indices of the points (N, 3) that Open3D's ``remove_statistical_outlier(k, std_ratio)``
    keeps, with the same floating-point operations in the same order (so the same set).

    A point's score is its mean distance to its k nearest points (itself included, as
    Open3D's search returns it); it is kept when 0 < score < mean + std_ratio · std over the
    cloud. ``order`` (a permutation) only changes the speed of the search. The distances are
    scipy's, computed as nanoflann's (dx² + dy² + dz², then √): the test against Open3D
    pins this, should either library change it.
    """
    if k < 1 or not std_ratio > 0:
        raise ValueError(f"statistical outlier removal needs k >= 1 and std_ratio > 0, "
                         f"got k={k!r}, std_ratio={std_ratio!r}")
    from scipy.spatial import cKDTree

    n = len(P)
    order = np.arange(n) if order is None else order
    Ps = P[order]
    dist, _ = cKDTree(Ps).query(Ps, k=min(k, n), workers=-1)   # ascending, as Open3D's
    total = np.zeros(n)
    for c in range(dist.shape[1]):                   # std::accumulate: left to right
        total += dist[:, c]
    score = np.empty(n)
    score[order] = total / dist.shape[1]
    # Cloud mean and deviation summed sequentially in point order (cumsum), as Open3D does.
    valid = score > 0
    mean = np.cumsum(np.where(valid, score, 0.0))[-1] / n
    sq_sum = np.cumsum(np.where(valid, (score - mean) * (score - mean), 0.0))[-1]
    threshold = mean + std_ratio * np.sqrt(sq_sum / (n - 1))
    return np.flatnonzero(valid & (score < threshold))


def _knn_normals(P: np.ndarray, k: int, *, order: np.ndarray) -> np.ndarray:
    """Open3D's k-NN PCA normals (N, 3) of the points, computed on ``P[order]``.

    A normal depends only on the point's k nearest, summed nearest first, so the order
    changes the speed, not the bits; but for exact distance ties (which of two equidistant
    points is k-th, or which is summed first), never met on the averaged voxel points.
    """
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P[order]))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
    N = np.empty_like(P)
    N[order] = np.asarray(cloud.normals)
    return N


def _orient_toward_cameras(cloud: o3d.geometry.PointCloud, centres: np.ndarray) -> None:
    from scipy.spatial import cKDTree

    P = np.asarray(cloud.points)
    N = np.asarray(cloud.normals)
    _, nearest = cKDTree(centres).query(P)
    flip = np.einsum("ij,ij->i", N, centres[nearest] - P) < 0
    N[flip] *= -1
    cloud.normals = o3d.utility.Vector3dVector(N)

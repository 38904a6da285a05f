"""Depth maps → one Open3D point cloud in the world frame of the poses.

Steps: a consistency check between neighbouring depth maps (a depth survives when it
reprojects onto agreeing depths in enough neighbours), back-projection to the world,
voxel down-sampling, statistical outlier removal, normals oriented toward the cameras.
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
    for j, dj in enumerate(depths):
        h, w = dj.shape
        count = np.zeros(h * w, np.int16)
        X_cam, idx = backproject(dj, K)
        X_w = X_cam @ T_world_cam[j][:3, :3].T + T_world_cam[j][:3, 3]
        for m in range(max(0, j - n_neighbours), min(len(depths), j + n_neighbours + 1)):
            if m == j:
                continue
            T_cam_world = np.linalg.inv(T_world_cam[m])
            Xm = X_w @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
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
    cloud = cloud.voxel_down_sample(voxel)
    if len(cloud.points) > settings.outlier_neighbours:
        o3d.utility.random.seed(seed)
        cloud, _ = cloud.remove_statistical_outlier(settings.outlier_neighbours,
                                                    settings.outlier_std)
    if len(cloud.points) >= 3:
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(settings.normal_neighbours))
        _orient_toward_cameras(cloud, T_world_cam[:, :3, 3])
    return FusionResult(cloud=cloud, voxel_size=voxel, n_consistent=tuple(kept))


def _orient_toward_cameras(cloud: o3d.geometry.PointCloud, centres: np.ndarray) -> None:
    from scipy.spatial import cKDTree

    P = np.asarray(cloud.points)
    N = np.asarray(cloud.normals)
    _, nearest = cKDTree(centres).query(P)
    flip = np.einsum("ij,ij->i", N, centres[nearest] - P) < 0
    N[flip] *= -1
    cloud.normals = o3d.utility.Vector3dVector(N)

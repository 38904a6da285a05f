"""Fusion of depth maps: consistency filter, world frame, normals toward the cameras."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from colonmatch.recon.fusion import (
    FusionSettings,
    backproject,
    consistency_counts,
    fuse_depth_maps,
    statistical_inliers,
)
from tests.fixtures.synthetic.scenes import plane_scene, sideways_poses

W, H = 120, 80
K = np.array([[90.0, 0, (W - 1) / 2], [0, 90.0, (H - 1) / 2], [0, 0, 1]])


def _plane_maps(n=5):
    scene = plane_scene(seed=0, distance_mm=30.0, tilt_deg=30.0)
    T = sideways_poses(n, 1.0)
    return scene, T, [scene.depth(K, Ti, (W, H)) for Ti in T]


def _distance_to_plane(scene, P):
    n = scene.normal / np.linalg.norm(scene.normal)
    return np.abs((P - scene.point) @ n)


def test_fused_points_lie_on_the_true_plane():
    scene, T, depths = _plane_maps()
    res = fuse_depth_maps(depths, T, K)
    P = np.asarray(res.cloud.points)
    assert len(P) > 1000
    assert np.percentile(_distance_to_plane(scene, P), 99) < 0.1
    # Normals point toward the cameras (into the lumen for a colon).
    N = np.asarray(res.cloud.normals)
    to_cam = T[len(T) // 2][:3, 3] - P
    assert (np.einsum("ij,ij->i", N, to_cam) > 0).all()
    assert abs(abs(N.mean(0) @ scene.normal) - 1) < 0.01


def test_inconsistent_depths_are_filtered():
    scene, T, depths = _plane_maps()
    bad = [d.copy() for d in depths]
    rng = np.random.default_rng(0)
    bad[2][20:40, 30:60] *= rng.uniform(0.6, 1.4, (20, 30)).astype(np.float32)
    counts = consistency_counts(bad, T, K, n_neighbours=2, rel_depth_tol=0.01)
    assert (counts[2][20:40, 30:60] == 0).mean() > 0.9
    assert (counts[2][60:, :] >= 2).mean() > 0.9
    strict = FusionSettings(rel_depth_tol=0.01, min_consistent=2, outlier_std=10.0)
    res = fuse_depth_maps(bad, T, K, settings=strict)
    d = _distance_to_plane(scene, np.asarray(res.cloud.points))
    assert np.percentile(d, 99.5) < 0.1


def test_fusion_is_scale_free():
    """Relative voxel and tolerances: the same maps in another unit give the same cloud."""
    _, T, depths = _plane_maps()
    a = fuse_depth_maps(depths, T, K)
    T2 = T.copy()
    T2[:, :3, 3] *= 0.01
    b = fuse_depth_maps([d * 0.01 for d in depths], T2, K)
    assert len(a.cloud.points) == len(b.cloud.points)
    np.testing.assert_allclose(np.asarray(b.cloud.points) * 100, np.asarray(a.cloud.points),
                               atol=1e-6)


def _noisy_cloud(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    P = np.column_stack([rng.uniform(0, 10, n), rng.uniform(0, 10, n), rng.normal(0, 0.05, n)])
    P[: n // 50] += rng.normal(0, 2.0, (n // 50, 3))       # outliers off the sheet
    return P[rng.permutation(n)]


def test_statistical_inliers_are_open3ds():
    """The same set as Open3D's remove_statistical_outlier, whatever order the search runs in."""
    P = _noisy_cloud()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    for k, std_ratio in [(20, 2.0), (5, 0.5), (50, 1.0)]:
        _, expected = cloud.remove_statistical_outlier(k, std_ratio)
        got = statistical_inliers(P, k, std_ratio, order=np.argsort(P[:, 0]))
        assert 0 < len(got) < len(P)
        np.testing.assert_array_equal(got, np.asarray(expected))


def _reference_fusion(depths, T, K, s: FusionSettings):
    """The straightforward fusion: Open3D's filters and normals on the points as they come."""
    counts = consistency_counts(depths, T, K, n_neighbours=s.n_neighbours,
                                rel_depth_tol=s.rel_depth_tol)
    pts = []
    for j, (d, c) in enumerate(zip(depths, counts, strict=True)):
        need = min(s.min_consistent, min(j, s.n_neighbours)
                   + min(len(depths) - 1 - j, s.n_neighbours))
        X, _ = backproject(np.where(c >= need, d, np.nan), K)
        pts.append(X @ T[j][:3, :3].T + T[j][:3, 3])
    voxel = s.voxel_rel * float(np.median(np.concatenate([d[np.isfinite(d)] for d in depths])))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(pts)))
    cloud = cloud.voxel_down_sample(voxel)
    cloud, _ = cloud.remove_statistical_outlier(s.outlier_neighbours, s.outlier_std)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(s.normal_neighbours))
    return np.asarray(cloud.points), np.asarray(cloud.normals)


def test_fusion_equals_the_straightforward_version_bit_for_bit():
    """Reordering the k-NN steps for speed changes no bit of the cloud (normals up to sign,
    which the orientation toward the cameras sets)."""
    _, T, depths = _plane_maps()
    rng = np.random.default_rng(1)
    noisy = [d * rng.uniform(0.97, 1.03, d.shape).astype(np.float32) for d in depths]
    s = FusionSettings(voxel_rel=0.002)
    P_ref, N_ref = _reference_fusion(noisy, T, K, s)
    res = fuse_depth_maps(noisy, T, K, settings=s)
    P, N = np.asarray(res.cloud.points), np.asarray(res.cloud.normals)
    assert len(P) > 1000
    np.testing.assert_array_equal(P, P_ref)
    same_sign = np.einsum("ij,ij->i", N, N_ref) > 0
    np.testing.assert_array_equal(N, np.where(same_sign[:, None], N_ref, -N_ref))

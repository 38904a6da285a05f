"""Fusion of depth maps: consistency filter, world frame, normals toward the cameras."""

from __future__ import annotations

import numpy as np

from colonmatch.recon.fusion import FusionSettings, consistency_counts, fuse_depth_maps
from data_tools.synthetic.scenes import plane_scene, sideways_poses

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

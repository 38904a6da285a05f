"""The OC view's crop: the fixation point of the sweep and a geodesic disc around it."""

from __future__ import annotations

import numpy as np

from colonmatch.recon.crop import CropSettings, crop_view, fixation_point, geodesic_from
from colonmatch.transforms import look_at


def _cylinder(radius=10.0, length=60.0, step=0.4, seed=0):
    rng = np.random.default_rng(seed)
    n = int(2 * np.pi * radius * length / step**2)
    theta, z = rng.uniform(-np.pi, np.pi, n), rng.uniform(-length / 2, length / 2, n)
    return np.c_[radius * np.cos(theta), radius * np.sin(theta), z], theta, z


def test_geodesic_distance_on_a_cylinder_is_the_arc_not_the_chord():
    P, theta, z = _cylinder()
    d = geodesic_from(P, np.array([10.0, 0.0, 0.0]), k=16)
    truth = np.hypot(10.0 * np.abs(theta), z)        # unrolled: arc along θ, straight along z
    near = (truth > 5) & (truth < 20)
    rel = d[near] / truth[near]
    # A k-NN graph's paths zig-zag a little: not shorter than the truth (but for starting at
    # the nearest sample, not the exact point), a few per cent longer.
    assert np.percentile(rel, 1) > 0.97
    assert np.median(rel) < 1.12
    # Half a turn away is 31 mm along the wall but 20 mm through the lumen.
    far = (np.abs(np.abs(theta) - np.pi) < 0.05) & (np.abs(z) < 1)
    assert np.all(d[far] > 30.0)


def test_crop_keeps_a_geodesic_disc_around_the_fixated_point():
    import open3d as o3d

    P, theta, z = _cylinder()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    # Cameras on the axis side looking at the wall point (10, 0, 0) from 6 mm away.
    target = np.array([10.0, 0.0, 0.0])
    T = np.stack([look_at(np.array([4.0, 0.0, dz]), target, np.array([0.0, 0.0, 1.0]))
                  for dz in np.linspace(-2, 2, 5)])
    assert np.linalg.norm(fixation_point(T) - target) < 1e-6
    res = crop_view(cloud, T, radius=12.0, settings=CropSettings(max_points=10**6))
    Q = np.asarray(res.cloud.points)
    arc = np.hypot(10.0 * np.abs(np.arctan2(Q[:, 1], Q[:, 0])), Q[:, 2])
    assert arc.max() <= 12.0 + 0.5
    assert np.linalg.norm(res.fixation_world - target) < 0.5
    # The Euclidean ball of the same radius holds more: it reaches farther round the bend.
    flat = crop_view(cloud, T, radius=12.0, settings=CropSettings(max_points=10**6, geodesic=False))
    assert flat.n_points > 1.05 * len(Q)


def test_points_across_an_occlusion_edge_are_measured_straight():
    rng = np.random.default_rng(0)
    wall = np.c_[rng.uniform(-20, 20, (4000, 2)), np.zeros(4000)]
    head = np.c_[rng.uniform(-3, 3, (300, 2)), np.full(300, 8.0)]   # a stalked polyp's head
    P = np.vstack([head, wall])
    d = geodesic_from(P, np.array([0.0, 0.0, 8.0]), k=8)
    assert np.all(np.isfinite(d))
    straight = np.linalg.norm(P[300:] - P[np.argmin(np.linalg.norm(P - [0, 0, 8.0], axis=1))], axis=1)
    np.testing.assert_allclose(d[300:], straight)

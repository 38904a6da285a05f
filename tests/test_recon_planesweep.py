"""Plane sweep against known depth: a two-view disparity search and ray-cast renders."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from colonmatch.errors import InputError
from colonmatch.recon.planesweep import (
    SweepSettings,
    inverse_depth_planes,
    plane_homography,
    plane_sweep,
    sweep,
    sweep_operands,
)
from colonmatch.recon.planesweep.geometry import coverage_count, footprint_spans
from colonmatch.recon.planesweep.warps import derotate_view
from colonmatch.transforms import look_at
from tests.fixtures.synthetic.scenes import bumpy_scene, plane_scene, sideways_poses

W, H = 160, 96
K = np.array([[100.0, 0, (W - 1) / 2], [0, 100.0, (H - 1) / 2], [0, 0, 1]])


def test_affine_warp_of_the_derotated_view_is_the_plane_warp():
    """The per-plane affine warp of the once-resampled view equals the homography's warp."""
    T_view_ref = np.eye(4)
    T_view_ref[:3, :3] = cv2.Rodrigues(np.array([0.03, -0.05, 0.02]))[0]
    T_view_ref[:3, 3] = [1.5, -0.5, 0.8]
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)), (0, 0), 2.0).astype(np.float32)
    q = 1.0 / inverse_depth_planes(18.0, 60.0, 8)
    A = K @ T_view_ref[:3, :3] @ np.linalg.inv(K)
    view = derotate_view(img, A, K @ T_view_ref[:3, 3], q, (W, H), 0.0)
    assert view is not None
    out = np.empty((H, W), np.float32)
    for p, d in enumerate(1.0 / q):
        Hm = plane_homography(K, K, T_view_ref, d)
        expect = cv2.warpPerspective(img, Hm, (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        view.warp(p, out)
        inside = cv2.erode((expect > 0).astype(np.uint8), np.ones((5, 5))) > 0
        assert inside.mean() > 0.5
        # Two interpolations instead of one: within a few gray levels on a blurred texture.
        assert np.median(np.abs(out - expect)[inside]) < 1.0
        assert np.percentile(np.abs(out - expect)[inside], 99) < 5.0


def test_coverage_count_matches_filled_polygons():
    rng = np.random.default_rng(1)
    quads = []
    for _ in range(6):
        c = np.array([W / 2, H / 2]) + rng.normal(size=2) * 20
        r, a0 = rng.uniform(50, 120), rng.uniform(0, np.pi / 2)
        ang = a0 + np.array([0, 0.5, 1, 1.5]) * np.pi + rng.uniform(-0.2, 0.2, 4)
        q = c + r * np.c_[np.cos(ang), np.sin(ang)]      # convex: corners in angular order
        quads.append(q if len(quads) % 2 else q[::-1])   # either winding
    quads = np.array(quads)
    # Brute force: a pixel centre is inside when it is on the inner side of all four edges.
    y, x = np.mgrid[0:H, 0:W].astype(float)
    expect = np.zeros((H, W), np.int32)
    for q in quads:
        e = np.roll(q, -1, 0) - q
        cross = [e[k, 0] * (y - q[k, 1]) - e[k, 1] * (x - q[k, 0]) for k in range(4)]
        expect += np.all(np.array(cross) >= 0, 0) | np.all(np.array(cross) <= 0, 0)
    np.testing.assert_array_equal(coverage_count(*footprint_spans(quads, H, W), W), expect)
    assert 0 < expect.mean() < len(quads)       # the quads do cross the image


def test_homography_maps_plane_points():
    T_view_ref = np.eye(4)
    T_view_ref[:3, :3] = cv2.Rodrigues(np.array([0.02, -0.03, 0.01]))[0]
    T_view_ref[:3, 3] = [1.5, -0.5, 0.3]
    d = 25.0
    uv = np.array([[10.0, 20.0], [80.0, 50.0], [150.0, 90.0]])
    X_ref = np.column_stack([(uv - K[[0, 1], [2, 2]]) / K[[0, 1], [0, 1]] * d, np.full(3, d)])
    X_view = X_ref @ T_view_ref[:3, :3].T + T_view_ref[:3, 3]
    expected = X_view[:, :2] / X_view[:, 2:] * [K[0, 0], K[1, 1]] + K[[0, 1], [2, 2]]
    Hm = plane_homography(K, K, T_view_ref, d)
    p = np.column_stack([uv, np.ones(3)]) @ Hm.T
    np.testing.assert_allclose(p[:, :2] / p[:, 2:], expected, atol=1e-9)


def test_two_view_sideways_shift_matches_disparity_search():
    """Two views, a pure sideways shift: the sweep is a disparity search (eq. 1 = SSD / 4)."""
    scene = plane_scene(seed=3, distance_mm=30.0, tilt_deg=25.0)
    baseline = 1.2
    T = sideways_poses(2, baseline)  # camera 1 sits +baseline along x
    ref_img, view_img = (scene.render(K, Ti, (W, H)) for Ti in T)
    T_view_ref = np.linalg.inv(T[1]) @ T[0]
    disparities = np.arange(1, 9)  # integer pixel shifts: exact warps
    fb = K[0, 0] * baseline
    near, far = fb / disparities[-1], fb / disparities[0]
    np.testing.assert_allclose(inverse_depth_planes(near, far, len(disparities)),
                               fb / disparities[::-1])
    costs = {}
    settings = SweepSettings(n_planes=len(disparities), window=5, max_ratio=1.0,
                             min_texture=0.0, min_view_fraction=0.0)
    dm = plane_sweep(ref_img, [view_img], K, T_view_ref[None], settings=settings,
                     depth_range=(near, far),
                     callback=lambda p, c: costs.__setitem__(p, c.copy()))
    # Reference: box-filtered squared differences for each integer shift, ref(u) = view(u − δ).
    a, b = ref_img.astype(np.float32), view_img.astype(np.float32)
    ref_costs = []
    for delta in disparities[::-1]:  # plane 0 is the nearest = the largest disparity
        shifted = np.zeros_like(b)
        shifted[:, delta:] = b[:, :-delta]
        ref_costs.append(cv2.boxFilter((a - shifted) ** 2 / 4, -1, (5, 5),
                                       borderType=cv2.BORDER_REFLECT))
    inner = np.s_[4:-4, 12:-4]  # away from the borders the shifted view is complete
    for p, c_ref in enumerate(ref_costs):
        np.testing.assert_allclose(costs[p][inner], c_ref[inner], rtol=1e-4, atol=1e-2)
    k_sweep = np.argmin(np.stack([costs[p] for p in range(len(disparities))]), 0)[inner]
    k_search = np.argmin(np.stack(ref_costs), 0)[inner]
    assert (k_sweep == k_search).mean() > 0.999
    truth = scene.depth(K, T[0], (W, H))
    err = np.abs(dm.depth - truth)[inner]
    ok = np.isfinite(err)
    assert ok.mean() > 0.8
    step_mm = 30.0**2 / fb  # one pixel of disparity at 30 mm
    assert np.median(err[ok]) < 0.1 * step_mm  # sub-plane refinement: a tenth of a step


def _bumpy_views(n=9, *, light=False, seed=0):
    scene = bumpy_scene(seed=seed, distance_mm=30.0)
    T = np.stack([look_at(np.array([-3 + 6 * i / (n - 1), 0.3 * np.sin(i), -1 + 0.1 * i]),
                          np.array([0.0, 0.0, 30.0]), np.array([0.0, -1.0, 0.0]))
                  for i in range(n)])
    images = [scene.render(K, Ti, (W, H), gain=(1 + 0.25 * (i - n // 2) / (n // 2)) if light
                           else 1.0, vignette=0.3 if light else 0.0) for i, Ti in enumerate(T)]
    ref = n // 2
    others = [i for i in range(n) if i != ref]
    T_view_ref = np.stack([np.linalg.inv(T[i]) @ T[ref] for i in others])
    return images[ref], [images[i] for i in others], T_view_ref, scene.depth(K, T[ref], (W, H))


@pytest.mark.parametrize("cost", ["variance", "zncc"])
def test_depth_of_a_bumpy_wall(cost):
    ref, views, T_view_ref, truth = _bumpy_views()
    settings = SweepSettings(cost=cost, n_planes=48, window=7 if cost == "variance" else 11)
    dm = plane_sweep(ref, views, K, T_view_ref, settings=settings, depth_range=(18.0, 60.0))
    err = np.abs(dm.depth - truth)
    ok = np.isfinite(err)
    assert ok.mean() > (0.8 if cost == "variance" else 0.4)
    assert np.median(err[ok]) < (0.15 if cost == "variance" else 0.5)
    assert np.percentile(err[ok], 90) < (1.0 if cost == "variance" else 2.5)
    assert np.all(dm.confidence[~ok] == 0)


@pytest.mark.parametrize("cost", ["variance", "zncc"])
def test_tracked_minima_equal_those_of_the_whole_cost_volume(cost):
    """The streaming minima (two threads of planes, merged) are those of the full volume."""
    ref, views, T_view_ref, _ = _bumpy_views()
    depths = inverse_depth_planes(18.0, 60.0, 24)
    costs = {}
    sweep(ref, views, K, T_view_ref, depths, cost=cost, window=7,
          callback=lambda p, c: costs.__setitem__(p, c.copy()))
    m = sweep(ref, views, K, T_view_ref, depths, cost=cost, window=7, threads=2)
    # From operands made once per frame (as reconstruct does): the same minima.
    m_op = sweep(sweep_operands(ref, cost, 7), [sweep_operands(v, cost, 7) for v in views], K,
                 T_view_ref, depths, cost=cost, window=7, threads=2)
    for a, b in zip(dataclasses.astuple(m), dataclasses.astuple(m_op), strict=True):
        np.testing.assert_array_equal(a, b)
    C = np.stack([costs[p] for p in range(len(depths))])                 # (P, H, W)
    left = np.concatenate([np.full_like(C[:1], np.inf), C[:-1]])
    right = np.concatenate([C[1:], np.full_like(C[:1], np.inf)])
    is_min = (C < left) & (C <= right)
    local = np.where(is_min, C, np.inf)
    order = np.sort(local, axis=0)
    k = np.argmin(local, axis=0)                                          # first of ties
    np.testing.assert_array_equal(m.k, k)
    np.testing.assert_array_equal(m.c_best, order[0])
    np.testing.assert_array_equal(m.c_second, order[1])
    i, j = np.indices(k.shape)
    np.testing.assert_array_equal(m.c_left, C[np.maximum(k - 1, 0), i, j])
    np.testing.assert_array_equal(m.c_right, C[np.minimum(k + 1, len(depths) - 1), i, j])


def test_robust_cost_survives_moving_light():
    ref, views, T_view_ref, truth = _bumpy_views(light=True)
    med = {}
    for cost in ("variance", "zncc"):
        s = SweepSettings(cost=cost, n_planes=48, window=11)
        d = plane_sweep(ref, views, K, T_view_ref, settings=s, depth_range=(18.0, 60.0)).depth
        err = np.abs(d - truth)
        med[cost] = np.nanmedian(err) if np.isfinite(err).any() else np.inf
        if cost == "zncc":
            assert np.isfinite(err).mean() > 0.4
    assert med["zncc"] < 0.5
    assert med["variance"] > 2 * med["zncc"]


def test_specular_and_textureless_pixels_are_rejected():
    ref, views, T_view_ref, _ = _bumpy_views()
    ref = ref.copy()
    ref[30:50, 40:80] = 128  # flat patch: no texture
    mask = np.zeros(ref.shape, bool)
    mask[60:80, 100:140] = True
    dm = plane_sweep(ref, views, K, T_view_ref, settings=SweepSettings(n_planes=32),
                     depth_range=(18.0, 60.0), ref_mask=mask)
    assert np.isnan(dm.depth[34:46, 44:76]).all()
    assert np.isnan(dm.depth[mask]).all()


def test_bad_settings_name_the_choices():
    with pytest.raises(InputError, match="valid: variance, zncc"):
        SweepSettings(cost="sad")
    with pytest.raises(InputError, match="MIN < MAX"):
        SweepSettings(depth_range=(10.0, 5.0))

"""The scope renderer (colonmatch/render/scope.py): depth, light and camera response on planes
of known geometry. The phantom's video is made with it; the phantom tests check that video
against its own truth."""

from __future__ import annotations

import numpy as np
import pytest

from colonmatch.ctc.mesh import ColonMesh
from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics
from colonmatch.render.scope import (
    LightSettings,
    ScopeRenderer,
    auto_gain,
    expose,
    ray_directions_cam,
    vignette,
)

K = Intrinsics(64, 48, 40.0, 40.0, 31.5, 23.5)


def _plane(z_mm: float, *, facing_camera: bool = True, half: float = 500.0) -> ColonMesh:
    """The square z = z_mm; its normals face the camera at the origin (−z) or away."""
    v = np.array([[-half, -half, z_mm], [half, -half, z_mm], [half, half, z_mm],
                  [-half, half, z_mm]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return ColonMesh(v, f, np.tile([0.0, 0.0, -1.0 if facing_camera else 1.0], (4, 1)))


def _vertex_normals(mesh):
    def appearance(hits):
        return np.full(3, 0.5, np.float32), mesh.vertex_normals[mesh.faces[hits.face_ids, 0]]
    return appearance


def test_a_plane_at_known_distance_has_that_depth_and_the_headlights_falloff():
    mesh = _plane(37.0)
    r = ScopeRenderer(mesh).render(np.eye(4), K, _vertex_normals(mesh))
    assert r.hit.all() and r.radiance.shape == (48, 64, 3) and r.depth_mm.shape == (48, 64)
    np.testing.assert_allclose(r.depth_mm, 37.0, rtol=1e-6)
    np.testing.assert_allclose(r.normals.reshape(-1, 3), [[0, 0, -1]] * r.hit.size, atol=1e-6)
    # On the axis the wall faces the tip: radiance = albedo·I/d² (+ the highlight there).
    light = LightSettings()
    centre = r.radiance[23:25, 31:33, 1].mean()
    on_axis = (0.5 + light.specular) * light.intensity_mm2 / 37.0**2
    assert centre == pytest.approx(on_axis, rel=1e-2)
    assert r.radiance[0, 0, 1] < 0.5 * centre                      # off-axis corner darker
    # Half the distance, four times the light.
    near = ScopeRenderer(_plane(18.5)).render(np.eye(4), K, _vertex_normals(mesh))
    assert near.radiance[23:25, 31:33, 1].mean() == pytest.approx(4 * centre, rel=2e-3)


def test_flat_shading_is_cos_incidence_only():
    mesh = _plane(30.0)
    T = np.eye(4)
    r = ScopeRenderer(mesh).render(T, K, _vertex_normals(mesh), shading="flat")
    d = ray_directions_cam(K)
    cos = 1.0 / np.linalg.norm(d, axis=-1)                          # plane facing the tip
    np.testing.assert_allclose(r.shading, cos, rtol=1e-5)
    np.testing.assert_allclose(r.radiance[..., 0], 0.5 * cos, rtol=1e-5)
    with pytest.raises(InputError, match="shading"):
        ScopeRenderer(mesh).render(T, K, _vertex_normals(mesh), shading="phong")


def test_a_wall_seen_from_behind_is_black_unless_two_sided():
    mesh = _plane(30.0, facing_camera=False)
    renderer = ScopeRenderer(mesh)
    one = renderer.render(np.eye(4), K, _vertex_normals(mesh))
    two = renderer.render(np.eye(4), K, _vertex_normals(mesh), two_sided=True)
    assert one.hit.all() and (one.radiance == 0).all()
    assert (two.radiance > 0).all()


def test_nothing_hit_is_nan_depth_and_no_light():
    mesh = _plane(-20.0)                                            # behind the camera
    r = ScopeRenderer(mesh).render(np.eye(4), K, _vertex_normals(mesh))
    assert not r.hit.any() and np.isnan(r.depth_mm).all() and (r.radiance == 0).all()
    assert np.isnan(r.normals).all() and (r.shading == 0).all()


def test_rows_render_one_field():
    mesh = _plane(30.0)
    renderer = ScopeRenderer(mesh)
    full = renderer.render(np.eye(4), K, _vertex_normals(mesh))
    field = renderer.render(np.eye(4), K, _vertex_normals(mesh), rows=np.arange(0, 48, 2))
    np.testing.assert_array_equal(field.radiance, full.radiance[0::2])
    np.testing.assert_array_equal(field.depth_mm, full.depth_mm[0::2])


def test_rays_are_z_one_and_a_fisheye_is_not_a_pinhole():
    d = ray_directions_cam(K)
    assert d.dtype == np.float32 and d.shape == (48, 64, 3) and (d[..., 2] == 1).all()
    np.testing.assert_allclose(d[0, 0, :2], [(0 - 31.5) / 40, (0 - 23.5) / 40], rtol=1e-6)
    fish = Intrinsics(64, 48, 40.0, 40.0, 31.5, 24.0, "fisheye", ())
    x = ray_directions_cam(fish)[24, 63, :2]             # 31.5 px right: θ = 31.5 / f
    np.testing.assert_allclose(x, [np.tan(31.5 / 40.0), 0.0], rtol=1e-4, atol=1e-7)
    assert x[0] > 1.05 * 31.5 / 40.0                     # the pinhole's would be 31.5 / f


def test_vignetting_is_one_at_the_centre_the_same_for_a_field_and_clipped():
    v = vignette(K, 0.3)
    assert v.shape == (48, 64) and v.dtype == np.float32
    assert v.max() <= 1.0 and v.min() >= 0.2
    k = Intrinsics(65, 49, 40.0, 40.0, 32.0, 24.0)
    w = vignette(k, 0.3)
    assert w[24, 32] == 1.0
    assert w[24, 0] == pytest.approx(1 - 0.3 * (32 / 32.5) ** 2)   # r = 1 at u − cx = W/2
    # The upper field with its own intrinsics (fy halved) sees the full frame's vignetting.
    big = Intrinsics(64, 48, 40.0, 40.0, 31.5, 24.0)
    np.testing.assert_allclose(vignette(big.upper_field(), 0.3),
                               vignette(big, 0.3, rows=np.arange(0, 48, 2)), atol=1e-6)
    assert vignette(K, 5.0).min() == pytest.approx(0.2)


def test_gain_puts_the_median_at_the_target_and_exposure_is_the_knee_and_gamma():
    light = LightSettings()
    rng = np.random.default_rng(0)
    rad = rng.uniform(0.0, 3.0, (20, 30, 3)).astype(np.float32)
    rad[:5] = 0.0                                                   # missed rays do not count
    g = auto_gain(rad, light)
    assert np.median(rad[5:, :, 1] * g) == pytest.approx(light.target_median, rel=1e-6)
    assert auto_gain(np.zeros((4, 4, 3), np.float32), light) == light.target_median
    img = expose(rad, g, light)                                     # no rng: no noise
    assert img.dtype == np.uint8 and (img[:5] == 0).all()
    expect = np.round((1 - np.exp(-light.knee * rad * g)) ** (1 / light.gamma) * 255)
    np.testing.assert_allclose(img, expect, atol=1)
    noisy = expose(rad, g, light, np.random.default_rng(1))
    assert not np.array_equal(noisy, img)
    assert np.array_equal(noisy, expose(rad, g, light, np.random.default_rng(1)))


@pytest.mark.parametrize("field, value", [("gamma", 0.0), ("intensity_mm2", float("nan")),
                                          ("specular", -0.1), ("vignetting", 1.5)])
def test_bad_light_settings_name_the_field(field, value):
    with pytest.raises(InputError, match=field):
        LightSettings(**{field: value})

"""The panels that check a match against the CT, driven without a browser (viewer.app +
viewer.inspect_panels): the frame slider, Fly to the registered scope, σ difference, residual
colours, the PNG of the side by side, and the CT slices read by reference."""

from __future__ import annotations

import contextlib
import types

import cv2
import numpy as np
import pytest

from tests.fixtures.synthetic.result_dir import make_result_dir


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from colonmatch.viewer.app import serve

    res = make_result_dir(tmp_path_factory.mktemp("inspect") / "result", n_patches=40)
    a = serve(res.root, port=0, block=False)
    yield a
    a.stop()


def test_the_frame_slider_renders_that_frame_from_the_registered_camera(app):
    from colonmatch.transforms import registered_camera

    s = app.scope
    assert s is not None and s.frames is not None
    m, k = app.scores, app.selected
    for j in (0, len(s.sweep) - 1):
        s.frame.value = j                     # fires the handler, as a drag in the browser does
        expect = registered_camera(m.T_ct_oc[k], s.sweep.T_oc_cam[j])
        np.testing.assert_allclose(s.T_ct_cam, expect)
        assert f"Frame {j} of {len(s.sweep)}" in s.figure.content
        assert s.virtual.shape == s.real.shape == (s.sweep.intrinsics.height,
                                                   s.sweep.intrinsics.width, 3)


def test_fly_to_the_registered_scope_takes_its_pose_and_field_of_view(app):
    cam = types.SimpleNamespace(position=None, look_at=None, up_direction=None, fov=None)
    client = types.SimpleNamespace(camera=cam, atomic=contextlib.nullcontext)
    app.fly_to_scope(client)
    T, k = app.scope.T_ct_cam, app.scope.sweep.intrinsics
    np.testing.assert_allclose(cam.position, T[:3, 3])
    view = np.asarray(cam.look_at) - np.asarray(cam.position)
    np.testing.assert_allclose(view / np.linalg.norm(view), T[:3, 2], atol=1e-9)   # +z looks
    np.testing.assert_allclose(np.asarray(cam.up_direction), -T[:3, 1], atol=1e-9)  # -y is up
    assert cam.fov == pytest.approx(2 * np.arctan(k.height / 2 / k.fy))


def test_the_side_by_side_png_holds_frame_and_rendering(app):
    png = app.scope.side_by_side_png()
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    h, w = app.scope.real.shape[:2]
    assert img.shape == (h, 2 * w + 4, 3)
    np.testing.assert_array_equal(img[:, :w], app.scope.real)
    np.testing.assert_array_equal(img[:, w + 4:], app.scope.virtual)


def test_blend_and_flicker_show_both_images(app):
    s = app.scope
    s.mode.value, s.alpha.value = "blend", 0.0
    np.testing.assert_array_equal(s.composite(), s.real)
    s.alpha.value = 1.0
    np.testing.assert_array_equal(s.composite(), s.virtual)
    s.mode.value = "flicker"
    shown = {s.composite().tobytes() for s._tick in (0, 1)}
    assert shown == {s.real.tobytes(), s.virtual.tobytes()}
    s.mode.value = "stacked"


def test_compare_colours_the_colon_by_the_sigma_ratio_of_two_methods(app):
    a, b = app.data.method_names[:2]
    app.set_method(a)
    own = app.vertex_colors()
    shown = []
    app.scene.show_heatmap = lambda rgb: shown.append(rgb)       # what reaches the scene
    try:
        app.gui.compare.value = b
        assert len(shown) == 1 and not np.array_equal(shown[0], own)
        assert "σ" in app.gui.legend.content
        app.gui.compare.value = "none"
        np.testing.assert_array_equal(shown[-1], own)
    finally:
        del app.scene.show_heatmap


def test_residual_colours_follow_the_distance_to_the_wall(app):
    from colonmatch.transforms import apply_T
    from colonmatch.viewer.residuals import ResidualScale

    sent = {}
    real = app.server.scene.add_point_cloud
    app.server.scene.add_point_cloud = lambda name, pts, col, **kw: sent.update(pts=pts, col=col)
    try:
        app.gui.residual_colours.value = True
        pts = sent["pts"]
        expect = ResidualScale().rgb(app.colon.distance(pts.astype(float)))
        np.testing.assert_array_equal(sent["col"], expect)
        k = app.selected
        assert np.allclose(pts[:3], apply_T(app.scores.T_ct_oc[k], app.data.cloud_oc[:3]),
                           atol=1e-4)
    finally:
        app.server.scene.add_point_cloud = real
        app.gui.residual_colours.value = False


def test_without_run_json_the_ct_slices_are_listed_as_not_shown(app):
    assert app.ct is None
    assert any("CT slices" in n for n in app.panel_notes)

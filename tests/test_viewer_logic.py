"""Viewer logic without a browser: colour scale, interpolation, GLB, PLY, result loading, handlers."""

from __future__ import annotations

import contextlib
import shutil
import struct
import types

import numpy as np
import pytest

from colonmatch.errors import InputError
from colonmatch.io.ply import read_ply, write_ply
from colonmatch.run.folders import ResultFolder
from colonmatch.viewer.colors import ColorScale, colormap_lut, default_range, patch_interpolation
from colonmatch.viewer.data import load_result
from colonmatch.viewer.glb import mesh_glb, read_glb_json, srgb_to_linear
from tests.fixtures.synthetic.result_dir import make_result_dir


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    return make_result_dir(tmp_path_factory.mktemp("viewer") / "result", n_patches=40)


@pytest.fixture(scope="module")
def app(result):
    from colonmatch.viewer.app import serve

    a = serve(result.root, port=0, block=False)
    yield a
    a.stop()


# ----- colour scale and interpolation -----

def test_scale_maps_low_sigma_to_bright_end_and_clips():
    s = ColorScale(1.0, 3.0)
    t = s.normalise(np.array([0.5, 1.0, 2.0, 3.0, 9.0, np.nan]))
    np.testing.assert_allclose(t[:5], [1.0, 1.0, 0.5, 0.0, 0.0])
    assert np.isnan(t[5])
    lut = colormap_lut("viridis")
    rgb = s.rgb(np.array([1.0, 3.0, np.nan]))
    assert tuple(rgb[0]) == tuple(lut[255])       # low σ: viridis' yellow end
    assert tuple(rgb[1]) == tuple(lut[0])         # high σ: its dark purple end
    assert tuple(rgb[2]) == (150, 150, 150)
    assert rgb.dtype == np.uint8


def test_log_scale_puts_the_geometric_mean_in_the_middle():
    s = ColorScale(0.5, 8.0, log=True, low_is_bright=False)
    np.testing.assert_allclose(s.normalise(np.array([0.5, 2.0, 8.0])), [0.0, 0.5, 1.0])
    np.testing.assert_allclose(s.ticks(3), [0.5, 2.0, 8.0])
    with pytest.raises(ValueError, match="vmin > 0"):
        ColorScale(0.0, 1.0, log=True)
    with pytest.raises(ValueError, match="valid: viridis"):
        ColorScale(0.0, 1.0, cmap="jet")


def test_legend_html_carries_range_and_title():
    html = ColorScale(0.5, 3.46).legend_html("σ of cpd (mm)")
    assert "linear-gradient" in html and "0.5" in html and "3.46" in html and "σ of cpd" in html


def test_default_range_ignores_nan_and_keeps_low_end():
    lo, hi = default_range(np.array([np.nan, 0.5, *np.linspace(2, 4, 98)]))
    assert lo == 0.5 and 3.5 < hi < 4.0


def test_interpolation_reproduces_patch_values_and_constants():
    rng = np.random.default_rng(0)
    centers = rng.uniform(-10, 10, (30, 3))
    verts = np.concatenate([centers, rng.uniform(-10, 10, (500, 3))])
    interp = patch_interpolation(verts, centers, k=4)
    np.testing.assert_allclose(interp.weight.sum(1), 1.0, rtol=1e-5)
    sigma = rng.uniform(0.5, 3, 30)
    v = interp(sigma)
    np.testing.assert_allclose(v[:30], sigma, rtol=1e-4)          # a centre keeps its own σ
    assert sigma.min() - 1e-9 <= v.min() and v.max() <= sigma.max() + 1e-9   # convex weights
    np.testing.assert_allclose(interp(np.full(30, 2.0)), 2.0)
    sigma[interp.index[40, 0]] = np.nan                             # NaN patches drop out
    assert np.isfinite(interp(sigma)[40])


# ----- GLB and PLY -----

def test_glb_is_double_sided_with_linear_vertex_colours():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    F = np.array([[0, 1, 2]])
    C = np.array([[255, 0, 0], [0, 128, 0], [0, 0, 0]], np.uint8)
    glb = mesh_glb(V, F, C, normals=np.tile([0, 0, 1.0], (3, 1)))
    assert struct.unpack_from("<I", glb, 8)[0] == len(glb)
    js = read_glb_json(glb)
    assert js["materials"][0]["doubleSided"] is True
    prim = js["meshes"][0]["primitives"][0]
    assert set(prim["attributes"]) == {"POSITION", "NORMAL", "COLOR_0"}
    acc = js["accessors"][prim["attributes"]["COLOR_0"]]
    assert acc["normalized"] and acc["componentType"] == 5123 and acc["type"] == "VEC4"
    # Read the colour buffer back: sRGB 128 → linear ≈ 0.216.
    view = js["bufferViews"][acc["bufferView"]]
    json_len = struct.unpack_from("<I", glb, 12)[0]
    start = 20 + json_len + 8 + view["byteOffset"]
    col = np.frombuffer(glb[start:start + view["byteLength"]], np.uint16).reshape(3, 4) / 65535
    np.testing.assert_allclose(col[1, 1], srgb_to_linear(128 / 255), atol=1e-4)
    np.testing.assert_allclose(col[0], [1, 0, 0, 1], atol=1e-4)
    with pytest.raises(ValueError, match="out of range"):
        mesh_glb(V, np.array([[0, 1, 5]]), C)


def test_glb_loads_in_trimesh_with_same_geometry():
    trimesh = pytest.importorskip("trimesh")
    import io

    rng = np.random.default_rng(1)
    V = rng.normal(size=(50, 3)).astype(np.float32)
    F = rng.integers(0, 50, (80, 3))
    scene = trimesh.load(io.BytesIO(mesh_glb(V, F, rng.integers(0, 255, (50, 3)).astype(np.uint8))),
                         file_type="glb")
    mesh = next(iter(scene.geometry.values()))
    assert len(mesh.faces) == 80


def test_ply_reader_binary_ascii_and_open3d(tmp_path):
    rng = np.random.default_rng(2)
    V = rng.normal(size=(20, 3)).astype(np.float32)
    N = V / np.linalg.norm(V, axis=1, keepdims=True)
    F = rng.integers(0, 20, (10, 3))
    write_ply(tmp_path / "b.ply", V, N, F)
    p = read_ply(tmp_path / "b.ply")
    np.testing.assert_allclose(p.points, V)
    np.testing.assert_allclose(p.normals, N)
    np.testing.assert_array_equal(p.faces, F)
    lines = ["ply", "format ascii 1.0", "element vertex 4", "property float x", "property float y",
             "property float z", "element face 1", "property list uchar int vertex_indices", "end_header",
             "0 0 0", "1 0 0", "1 1 0", "0 1 0", "4 0 1 2 3"]
    (tmp_path / "a.ply").write_text("\n".join(lines) + "\n")
    q = read_ply(tmp_path / "a.ply")
    np.testing.assert_array_equal(q.faces, [[0, 1, 2], [0, 2, 3]])      # the quad, fanned
    o3d = pytest.importorskip("open3d")
    mesh = o3d.geometry.TriangleMesh()
    mesh.vertices, mesh.triangles = o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F)
    mesh.vertex_normals = o3d.utility.Vector3dVector(N)
    o3d.io.write_triangle_mesh(str(tmp_path / "o.ply"), mesh)
    r = read_ply(tmp_path / "o.ply")
    np.testing.assert_allclose(r.points, V, atol=1e-6)
    np.testing.assert_array_equal(r.faces, F)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(V))
    pcd.colors = o3d.utility.Vector3dVector(np.full((20, 3), 0.5))
    o3d.io.write_point_cloud(str(tmp_path / "c.ply"), pcd)
    c = read_ply(tmp_path / "c.ply")
    assert len(c.faces) == 0 and c.colors is not None and abs(int(c.colors[0, 0]) - 127) <= 1
    (tmp_path / "t.ply").write_bytes((tmp_path / "b.ply").read_bytes()[:300])
    with pytest.raises(InputError, match="t.ply.*truncated"):
        read_ply(tmp_path / "t.ply")


# ----- result folder -----

def test_load_result_reads_every_stage(result):
    d = load_result(result.root)
    assert d.method_names == ("cpd", "icp-point")
    assert len(d.vertices) == result.n_vertices and len(d.centers_mm) == result.n_patches
    cpd = d.method("cpd")
    assert cpd.best == result.best["cpd"] == result.polyp_patches[1]
    assert cpd.rank[cpd.best] == 1 and cpd.sigma_over_min[cpd.best] == 1.0
    assert cpd.T_ct_oc.shape == (result.n_patches, 4, 4)
    assert d.cloud_oc is not None and d.camera is not None and len(d.camera.frames) == 6
    assert d.target_polyp_id == 1 and d.polyp_diameters == {1: 15.0, 2: 8.0}
    assert d.correct_patch(d.method("icp-point")) == result.polyp_patches[1]
    assert d.notes == ()
    # Normals point into the lumen: towards the tube's axis.
    radial = d.vertices[:, 1:] / np.linalg.norm(d.vertices[:, 1:], axis=1, keepdims=True)
    assert np.all((d.vertex_normals[:, 1:] * radial).sum(1) < -0.99)
    # The score folder itself works too.
    assert ResultFolder.open(result.root / "score").ctc == result.root / "ctc"


def _copy(result, tmp_path):
    dst = tmp_path / "r"
    shutil.copytree(result.root, dst)
    return dst


@pytest.mark.parametrize("damage, message", [
    (lambda r: (r / "ctc" / "colon.ply").unlink(), r"colon.ply: missing: the CTC mesh"),
    (lambda r: (r / "ctc" / "colon.ply").write_bytes(b"not a mesh"), r"colon.ply: not a PLY"),
    (lambda r: (r / "ctc" / "patches.npz").write_bytes(b"PK\x03\x04junk"), r"patches.npz: unreadable"),
    (lambda r: (r / "score" / "scores.csv").unlink(), r"scores.csv: missing: the σ table"),
    (lambda r: (r / "score" / "scores.csv").write_text("a,b\n1,2\n"), r"scores.csv: not a scores table"),
    (lambda r: (r / "score" / "scores.csv").write_text(
        "patch_id,method,sigma,rank,sigma_over_min,cx,cy,cz,label,polyp_id,fitness\n"
        "999,cpd,1,1,1,0,0,0,wall,-1,1\n"), r"patch_id 999 outside the 40"),
    (lambda r: (r / "score" / "scores.csv").write_text(
        "\n".join((r / "score" / "scores.csv").read_text().splitlines()[:30]) + "\n"),
     r"scores.csv: method 'cpd' has 29 of the 40 patches"),
    (lambda r: (r / "score" / "scores.csv").write_text(
        (r / "score" / "scores.csv").read_text().replace("\n1,cpd,", "\n1,cpd,-", 1)),
     r"scores.csv: line 3: .*σ ≥ 0"),
    (lambda r: (r / "score" / "transforms.npz").write_bytes(b"junk"), r"transforms.npz: unreadable"),
    (lambda r: (r / "score" / "summary.json").write_text("{"), r"summary.json: corrupt JSON"),
    (lambda r: (r / "recon" / "poses.txt").write_text("0 1 2\n"), r"poses.txt: line 1"),
    (lambda r: shutil.rmtree(r / "score"), r"not a result folder"),
])
def test_missing_or_corrupt_file_is_named(result, tmp_path, damage, message):
    r = _copy(result, tmp_path)
    damage(r)
    with pytest.raises(InputError, match=message):
        load_result(r)


def test_optional_files_missing_become_notes(result, tmp_path):
    r = _copy(result, tmp_path)
    shutil.rmtree(r / "recon")
    (r / "score" / "transforms.npz").unlink()
    d = load_result(r)
    assert d.cloud_oc is None and d.camera is None and d.method("cpd").T_ct_oc is None
    assert any("recon" in n for n in d.notes) and any("transforms.npz" in n for n in d.notes)
    with pytest.raises(InputError, match="result folder not found"):
        load_result(tmp_path / "nowhere")


# ----- the app's handlers, driven through the GUI handles' values -----

def test_app_starts_on_cpd_best_match(app, result):
    assert app.url.startswith("http://127.0.0.1:")
    assert app.method == "cpd" and app.selected == result.polyp_patches[1]
    assert "true match" in app._info.content and "rank **1**" in app._info.content
    assert "| 2 | 8.0 | 1.95 | 3.9 |" in app._table.content      # Table 1: wrong polyp at 3.9×
    assert app._rows[0].label.startswith("#1  patch 13")
    assert app.open_time_s < 5.0
    names = [t.name for t in app._chart.figure.data]
    assert names[:2] == ["patches", "polyp candidates"] and "match (min σ)" in names


def test_method_dropdown_recolours_and_reselects(app, result):
    before = app.vertex_colors().copy()
    app._method.value = "icp-point"
    try:
        assert app.method == "icp-point" and app.selected == result.best["icp-point"]
        assert np.abs(app.vertex_colors().astype(int) - before).sum(1).mean() > 20
        assert app._range.value[0] == pytest.approx(app.scores.sigma.min(), abs=app._range.step)
        assert app._rows[0].label.startswith(f"#1  patch {result.best['icp-point']}")
        assert app._chart.figure.layout.title.text == "σ per patch (icp-point)"
    finally:
        app._method.value = "cpd"
    assert app.method == "cpd"


def test_range_log_and_colormap_controls(app):
    app._range.value = (1.0, 2.5)
    assert (app.scale.vmin, app.scale.vmax) == (1.0, 2.5)
    c = app.vertex_colors()
    lut = colormap_lut("viridis")
    assert (c == lut[0]).all(1).any()                        # σ ≥ 2.5 clipped to the dark end
    app._log.value = True
    assert app.scale.log and app._chart.figure.layout.yaxis.type == "log"
    app._cmap.value = "magma"
    assert app.scale.cmap == "magma" and not np.array_equal(app.vertex_colors(), c)
    app._log.value, app._cmap.value = False, "viridis"


def test_ranked_list_row_selects_and_overlays_cloud(app, result):
    app._rows[1].value = True                      # a click on the second row
    k = int(app.scores.top(2)[1])
    assert app.selected == k == result.polyp_patches[2]
    assert f"**patch {k}**" in app._info.content and "rank **2**" in app._info.content
    cloud = app.server.scene.get_handle_by_name("/oc/cloud")
    T = app.scores.T_ct_oc[k]
    expect = app.data.cloud_oc @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(cloud.points, expect, atol=1e-3)
    # The cameras stay on the winning transform: frustum j is where T_ct_oc[best] @ T_oc_cam[j]
    # puts camera j (rotation without the similarity's scale).
    from colonmatch.transforms import quat_to_R

    assert len(app._frustums) == 6       # all of the six (at most max_frustums)
    T_best = app.scores.T_ct_oc[app.scores.best]
    T_cam = T_best @ app.data.camera.T_oc_cam[0]
    np.testing.assert_allclose(app._frustums[0].position, T_cam[:3, 3], atol=1e-6)
    w, x, y, z = app._frustums[0].wxyz
    np.testing.assert_allclose(quat_to_R([x, y, z, w]), T_cam[:3, :3] / 1.3, atol=1e-6)
    assert app._frames_drawn.wait(30)                  # frame images, decoded in the background
    assert app._frustums[0].image is not None and app._frustums[0].image.shape[1] == 64
    app.select(result.polyp_patches[1])


def test_marker_click_selects_its_patch(app):
    ev = types.SimpleNamespace(instance_index=7, client=None)
    app._on_marker_click(ev)
    assert app.selected == 7
    app.select(app.scores.best)


def test_wall_click_selects_the_nearest_patch(app):
    pytest.importorskip("open3d")
    k = 17
    c = app.data.centers_mm[k]
    origin = np.array([c[0], 0.0, 0.0])                 # on the tube's axis, inside the lumen
    app._on_mesh_click(types.SimpleNamespace(ray_origin=tuple(origin), ray_direction=tuple(
        (c - origin) / np.linalg.norm(c - origin)), client=None))
    assert app.selected == k
    app.select(app.scores.best)


def test_fly_to_puts_camera_in_lumen_looking_at_patch(app):
    class Client:
        camera = types.SimpleNamespace(position=None, look_at=None, up_direction=None)

        def atomic(self):
            return contextlib.nullcontext()

    c = Client()
    k = app.selected
    pos, target = app.fly_to(c)
    centre, normal = app.data.centers_mm[k], app.data.normals[k]
    np.testing.assert_allclose(c.camera.look_at, centre)
    np.testing.assert_allclose(c.camera.position, centre + normal * app.settings.fly_distance_mm)
    assert np.linalg.norm(c.camera.position[1:]) < 25.0        # inside the tube of radius 25 mm
    assert abs(np.dot(c.camera.up_direction, normal)) < 1e-9


def test_export_html_is_standalone(app):
    html = app.export_html()
    assert html.lstrip().lower().startswith("<!doctype html") and "__VISER_EMBED_DATA__" in html


def test_cli_bad_folder_is_one_line_exit_2(tmp_path, monkeypatch, capsys):
    from colonmatch.cli import main

    monkeypatch.setattr("sys.argv", ["colonmatch", "view", str(tmp_path / "nope")])
    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nope: result folder not found" in err


def test_frames_come_from_the_source_video_when_no_images(result, tmp_path):
    cv2 = pytest.importorskip("cv2")
    r = _copy(result, tmp_path)
    shutil.rmtree(r / "recon" / "frames")
    video = r / "video.avi"        # inside the result folder: the viewer reads nothing outside
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for k in range(6):
        w.write(np.full((48, 64, 3), 40 * k, np.uint8))
    w.release()
    import dataclasses

    from colonmatch.recon.record import load_recon_record, write_recon_record

    write_recon_record(r / "recon", dataclasses.replace(load_recon_record(r / "recon"),
                                                        source=str(video)))
    d = load_result(r)
    assert d.camera.frames == () and d.camera.video == video
    from colonmatch.viewer.cameras import OcCameras

    frames = OcCameras._video_frames(types.SimpleNamespace(
        data=d, _frustum_indices=lambda: np.arange(6)))
    assert sorted(frames) == list(range(6)) and abs(int(frames[5].mean()) - 200) < 10


def test_cli_view_serves_on_localhost(result):
    import signal
    import subprocess
    import sys
    import urllib.request

    proc = subprocess.Popen([sys.executable, "-m", "colonmatch", "view", str(result.root), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            encoding="utf-8", errors="replace")
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("open http"):
                break
        url = lines[-1].split()[1]
        assert url.startswith("http://127.0.0.1:"), "".join(lines)
        assert any("40 patches" in s for s in lines)
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read(2000).lower()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()

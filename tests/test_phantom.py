"""The phantom generator against its own truth, checked through the written files."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

from colonmatch.io.ct import read_ct
from colonmatch.io.intrinsics import read_intrinsics
from colonmatch.io.trajectory import read_tum


def _digest(folder):
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _trilinear(ct, points_mm):
    from scipy.ndimage import map_coordinates

    ijk = ct.physical_to_index(points_mm)
    return map_coordinates(ct.hu_zyx, ijk[:, ::-1].T, order=1)


def _scene(case):
    import open3d as o3d

    mesh = o3d.t.io.read_triangle_mesh(str(case / "phantom.stl"))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    return scene


def test_same_seed_same_bytes(tmp_path):
    from colonmatch.phantom import make_phantom

    kw = dict(seed=3, preset="random", width=96, height=32, n_frames=3, spacing_mm=(1.6, 1.6, 2.0),
              progress=False)
    make_phantom(tmp_path / "a", **kw)
    make_phantom(tmp_path / "b", **kw)
    a, b = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert a.keys() == b.keys() and "video.mp4" in a and "ct.nii.gz" in a
    assert a == b
    make_phantom(tmp_path / "c", **{**kw, "seed": 4})
    assert _digest(tmp_path / "c")["ct.nii.gz"] != a["ct.nii.gz"]


def test_paper_polyps_are_8_and_15_mm(small_paper_case):
    """Measured on the written STL: the footprint of each bump above the polyp-free wall."""
    import open3d as o3d

    from colonmatch.phantom.geometry import make_colon
    from colonmatch.phantom.settings import preset_settings

    truth = json.loads((small_paper_case / "truth.json").read_text())
    assert sorted(p["diameter_mm"] for p in truth["polyps"]) == [8.0, 15.0]
    colon = make_colon(preset_settings("paper", 0))
    v = np.asarray(o3d.io.read_triangle_mesh(str(small_paper_case / "phantom.stl")).vertices)
    for p in truth["polyps"]:
        near = v[np.linalg.norm(v - p["base_center"], axis=1) < 15.0]
        s, th, rho = colon.tube_coords(near)
        bump = colon.base_radius(s, th) - colon.fold_height(s, th) - rho
        top = near[bump > 0.005]
        width = max(np.linalg.norm(a - b) for a in top for b in top[::7])
        assert abs(width - p["diameter_mm"]) < 0.5, (p["diameter_mm"], width)
        assert abs(bump.max() - p["height_mm"]) < 0.05


def test_ct_air_at_apex_and_tissue_inside_polyp(small_paper_case):
    ct = read_ct(small_paper_case / "ct.nii.gz")
    truth = json.loads((small_paper_case / "truth.json").read_text())
    assert abs(ct.origin_xyz).min() > 1.0, "origin should be non-zero"
    for p in truth["polyps"]:
        apex, n = np.array(p["apex"]), np.array(p["normal"])
        lumen = _trilinear(ct, (apex + 2.0 * n)[None])[0]
        wall = _trilinear(ct, (apex - 1.0 * n)[None])[0]
        assert lumen < -850, f"polyp {p['id']}: {lumen} HU 2 mm above the apex, expected air"
        assert -150 < wall < 150, f"polyp {p['id']}: {wall} HU 1 mm inside the apex, expected soft tissue"
        # The half-way level (-480 HU) sits on the apex within a fraction of a voxel.
        ts = np.linspace(-1.5, 1.5, 61)
        prof = _trilinear(ct, apex + ts[:, None] * n)
        crossing = ts[np.argmin(np.abs(prof - (-480)))]
        assert abs(crossing) < 0.3


def test_depth_gt_matches_recast_mesh(small_paper_case):
    K = read_intrinsics(small_paper_case / "intrinsics.json").upper_field()
    _, T = read_tum(small_paper_case / "trajectory_gt.txt")
    scene = _scene(small_paper_case)
    import open3d as o3d

    for k in (0, len(T) - 1):
        depth = np.load(small_paper_case / "depth_gt" / f"{k:06d}.npy")
        assert depth.shape == (K.height, K.width) and depth.dtype == np.float32
        u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
        d_cam = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)], -1).reshape(-1, 3)
        d_w = d_cam @ T[k][:3, :3].T
        rays = np.concatenate([np.broadcast_to(T[k][:3, 3], d_w.shape), d_w], 1).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(depth.shape)
        ok = np.isfinite(t) & np.isfinite(depth)
        assert ok.mean() > 0.99
        assert np.abs(t[ok] - depth[ok]).max() < 1e-3 * np.nanmax(depth)
        assert 5.0 < np.nanmedian(depth) < 80.0


def test_polyps_visible_where_listed(small_paper_case):
    import open3d as o3d

    truth = json.loads((small_paper_case / "truth.json").read_text())
    K = read_intrinsics(small_paper_case / "intrinsics.json")
    _, T = read_tum(small_paper_case / "trajectory_gt.txt")
    scene = _scene(small_paper_case)
    target = next(p for p in truth["polyps"] if p["id"] == truth["target_polyp_id"])
    assert target["diameter_mm"] == 15.0
    assert target["frames_visible"] == list(range(len(T))), "the sweep sees its polyp in every frame"
    for p in truth["polyps"]:
        apex = np.array(p["apex"])
        for k in p["frames_visible"]:
            Tcw = np.linalg.inv(T[k])
            pc = Tcw[:3, :3] @ apex + Tcw[:3, 3]
            u, v = K.fx * pc[0] / pc[2] + K.cx, K.fy * pc[1] / pc[2] + K.cy
            assert pc[2] > 0 and 0 <= u < K.width and 0 <= v < K.height
            eye = T[k][:3, 3]
            ray = np.concatenate([eye, apex - eye])[None].astype(np.float32)
            assert scene.cast_rays(o3d.core.Tensor(ray))["t_hit"].numpy()[0] > 0.99
            # 15-35 mm from the tip, as the sweep promises.
            assert 14.0 < np.linalg.norm(apex - eye) < 36.0


def test_video_frames_decode_with_the_stated_size(small_paper_case):
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(small_paper_case / "video.mp4"))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8) for f in reader]
    assert tuple(meta["size"]) == (320, 90) and len(frames) == 6
    img = frames[0].reshape(90, 320, 3).astype(float)
    assert 30 < img.mean() < 220 and img[..., 0].mean() > img[..., 2].mean(), "pinkish, exposed"


@pytest.mark.parametrize("args, message", [
    (["--preset", "nope"], "unknown preset"),
    (["--size", "100"], "WIDTHxHEIGHT"),
    (["--size", "101x40"], "must be even"),
    (["--frames", "1"], "at least 2 frames"),
    (["--camera", "orthographic"], "unknown model"),
])
def test_bad_arguments(tmp_path, args, message):
    out = tmp_path / "case"
    r = subprocess.run([sys.executable, "-m", "colonmatch.cli", "phantom", str(out), *args],
                       capture_output=True, text=True, encoding="utf-8", errors="replace")
    assert r.returncode == 2
    assert message in r.stderr and r.stderr.count("\n") == 1
    assert not out.exists()


def test_existing_output_is_not_overwritten(tmp_path):
    out = tmp_path / "case"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    r = subprocess.run([sys.executable, "-m", "colonmatch.cli", "phantom", str(out)],
                       capture_output=True, text=True, encoding="utf-8", errors="replace")
    assert r.returncode == 2 and "not empty" in r.stderr
    assert (out / "mine.txt").read_text() == "keep"

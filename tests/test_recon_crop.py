"""The crop stage: `crop_view`, the crop folder (`write_crop` / `load_crop`), `crop_to_dir` and
`colonmatch crop`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from colonmatch.cli import _register, app
from colonmatch.errors import InputError
from colonmatch.io.atomic import MARKER
from colonmatch.recon.crop import (
    CropSettings,
    crop_to_dir,
    crop_view,
    geodesic_from,
    load_crop,
    write_crop,
)
from colonmatch.transforms import look_at

_register()


def _cylinder_cloud(radius=10.0, length=60.0, step=0.4, seed=0):
    """A colon-like tube along z, normals into the lumen, as an Open3D cloud."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    n = int(2 * np.pi * radius * length / step**2)
    theta, z = rng.uniform(-np.pi, np.pi, n), rng.uniform(-length / 2, length / 2, n)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        np.c_[radius * np.cos(theta), radius * np.sin(theta), z]))
    cloud.normals = o3d.utility.Vector3dVector(np.c_[-np.cos(theta), -np.sin(theta), np.zeros(n)])
    return cloud


def _sweep(n=9):
    """Cameras near the tube's axis, all looking at the wall point (10, 0, 0), 10 mm away."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([look_at(np.array([0.0, 2 * np.cos(t), 2 * np.sin(t)]), np.array([10.0, 0, 0]),
                             np.array([0.0, 0.0, 1.0])) for t in a])


def _reference_crop(cloud, T_world_cam, *, settings, radius=None):
    """The crop as `colonmatch.recon.roi.crop_to_roi` did it before it became a stage (verbatim
    but for the return value): the reference `crop_view` must reproduce bit for bit."""
    import open3d as o3d

    pts = np.asarray(cloud.points)
    c, dz = T_world_cam[:, :3, 3], T_world_cam[:, :3, 2]
    A = np.eye(3)[None] - dz[:, :, None] * dz[:, None, :]
    f = np.linalg.solve(A.sum(0), np.einsum("nij,nj->i", A, c))
    f = pts[np.argmin(np.linalg.norm(pts - f, axis=1))]
    cam_d = float(np.median(np.linalg.norm(T_world_cam[:, :3, 3] - f, axis=1)))
    radius = settings.radius_ratio * cam_d if radius is None else float(radius)
    keep = np.flatnonzero(np.linalg.norm(pts - f, axis=1) <= radius)
    roi = cloud.select_by_index(o3d.utility.IntVector(keep.tolist()))
    if len(keep) > settings.max_points:
        voxel = np.sqrt(np.pi * radius**2 / settings.max_points)
        thin = roi.voxel_down_sample(voxel)
        if len(thin.points) > 1.2 * settings.max_points:
            thin = roi.voxel_down_sample(voxel * np.sqrt(len(thin.points) / settings.max_points))
        roi = thin
    if settings.geodesic:
        d = geodesic_from(np.asarray(roi.points), f, settings.graph_neighbours)
        roi = roi.select_by_index(o3d.utility.IntVector(np.flatnonzero(d <= radius).tolist()))
    return roi, f, radius, cam_d


@pytest.mark.parametrize("radius", [None, 12.0])
@pytest.mark.parametrize("geodesic", [True, False])
def test_crop_view_is_the_old_crop_bit_for_bit(radius, geodesic):
    cloud, T = _cylinder_cloud(), _sweep()
    settings = CropSettings(max_points=800, geodesic=geodesic)
    res = crop_view(cloud, T, settings=settings, radius=radius)
    ref, f, r, cam_d = _reference_crop(cloud, T, settings=settings, radius=radius)
    np.testing.assert_array_equal(np.asarray(res.cloud.points), np.asarray(ref.points))
    np.testing.assert_array_equal(np.asarray(res.cloud.normals), np.asarray(ref.normals))
    np.testing.assert_array_equal(res.fixation_world, f)
    assert (res.radius, res.camera_distance, res.n_points) == (r, cam_d, len(ref.points))
    assert res.settings == settings and res.radius_rule == ("ratio" if radius is None else "given")
    # What the crop is: the wall around the fixated point (10, 0, 0), 10 mm from the cameras,
    # within the radius (0.6 x 10 mm by the ratio), thinned to about max_points.
    assert np.linalg.norm(res.fixation_world - [10.0, 0, 0]) < 0.5
    assert abs(res.camera_distance - np.hypot(10.0, 2.0)) < 0.5
    assert res.radius == pytest.approx(12.0 if radius else 0.6 * res.camera_distance)
    Q = np.asarray(res.cloud.points)
    assert np.linalg.norm(Q - res.fixation_world, axis=1).max() <= res.radius
    arc = np.hypot(10.0 * np.abs(np.arctan2(Q[:, 1], Q[:, 0])), Q[:, 2])
    if geodesic:
        assert arc.max() <= res.radius + 0.5
    assert settings.min_points <= res.n_points <= 1.2 * settings.max_points


def test_too_few_points_in_the_crop_is_an_input_error():
    with pytest.raises(InputError, match="does not cover the polyp"):
        crop_view(_cylinder_cloud(), _sweep(), radius=1.0)
    with pytest.raises(InputError, match="parallel"):
        crop_view(_cylinder_cloud(), _sweep()[:1])
    with pytest.raises(InputError, match="radius"):
        crop_view(_cylinder_cloud(), _sweep(), radius=-3.0)


def test_write_and_load_crop_round_trip(tmp_path):
    res = crop_view(_cylinder_cloud(), _sweep(), settings=CropSettings(max_points=500, graph_neighbours=12))
    write_crop(tmp_path / "crop", res)
    back = load_crop(tmp_path / "crop")
    np.testing.assert_array_equal(np.asarray(back.cloud.points), np.asarray(res.cloud.points))
    np.testing.assert_array_equal(np.asarray(back.cloud.normals), np.asarray(res.cloud.normals))
    np.testing.assert_array_equal(back.fixation_world, res.fixation_world)
    assert (back.radius, back.camera_distance, back.n_points, back.settings, back.radius_rule) == (
        res.radius, res.camera_distance, res.n_points, res.settings, res.radius_rule)
    meta = json.loads((tmp_path / "crop" / "crop.json").read_text())
    assert meta["radius_rule"] == "ratio" and meta["settings"]["graph_neighbours"] == 12


def test_load_crop_names_the_bad_file(tmp_path):
    write_crop(tmp_path / "c", crop_view(_cylinder_cloud(), _sweep()))
    meta = (tmp_path / "c" / "crop.json").read_text()
    (tmp_path / "c" / "crop.json").write_text("{not json")
    with pytest.raises(InputError, match=r"crop\.json: corrupt"):
        load_crop(tmp_path / "c")
    (tmp_path / "c" / "crop.json").write_text(meta.replace('"radius_rule": "ratio"', '"radius_rule": "x"'))
    with pytest.raises(InputError, match=r"crop\.json: unknown radius_rule 'x'; valid: ratio, given"):
        load_crop(tmp_path / "c")
    (tmp_path / "c" / "crop.json").write_text(meta)
    (tmp_path / "c" / "cloud.ply").write_bytes(b"ply\ngarbage")
    with pytest.raises(InputError, match=r"cloud\.ply: not a PLY file"):
        load_crop(tmp_path / "c")
    (tmp_path / "c" / "cloud.ply").unlink()
    with pytest.raises(InputError, match=r"cloud\.ply: missing"):
        load_crop(tmp_path / "c")


def _recon_dir(folder, cloud=None, T=None):
    """A reconstruction folder as `colonmatch reconstruct` writes it: cloud.ply and poses.txt."""
    import open3d as o3d

    from colonmatch.io.trajectory import write_tum

    folder.mkdir(parents=True)
    T = _sweep() if T is None else T
    o3d.io.write_point_cloud(str(folder / "cloud.ply"), _cylinder_cloud() if cloud is None else cloud)
    write_tum(folder / "poses.txt", np.arange(len(T), dtype=float), T)
    return folder


def _listing(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_crop_to_dir_refuses_an_out_folder_that_holds_the_input(tmp_path):
    rec = _recon_dir(tmp_path / "case" / "recon")
    before = _listing(tmp_path)
    for out in (rec, rec.parent, tmp_path / "case" / "recon" / ".." / "recon"):
        with pytest.raises(InputError, match="would delete the input"):
            crop_to_dir(rec, out, overwrite=True)
    assert _listing(tmp_path) == before


def test_crop_to_dir_leaves_nothing_behind_on_an_error(tmp_path):
    rec = _recon_dir(tmp_path / "recon")
    before = _listing(tmp_path)
    with pytest.raises(InputError, match=r"recon/cloud\.ply: only \d+ reconstructed points"):
        crop_to_dir(rec, tmp_path / "crop", settings=CropSettings(min_points=10**6))
    (rec / "poses.txt").write_text("0 1 2 3\n")
    with pytest.raises(InputError, match=r"poses\.txt: line 1"):
        crop_to_dir(rec, tmp_path / "crop")
    (rec / "poses.txt").unlink()
    before = _listing(tmp_path)
    # An existing crop (colonmatch's: it holds the marker) survives a failed overwrite untouched.
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "keep.txt").write_text("mine")
    (tmp_path / "old" / MARKER).write_text("colonmatch crop\n")
    with pytest.raises(InputError, match=r"poses\.txt: trajectory file not found"):
        crop_to_dir(rec, tmp_path / "old", overwrite=True)
    assert _listing(tmp_path) == sorted([*before, "old", "old/keep.txt", f"old/{MARKER}"])
    with pytest.raises(InputError, match="not empty"):
        crop_to_dir(rec, tmp_path / "old")


def test_cli_crop_gives_the_cloud_crop_view_gives(tmp_path):
    import open3d as o3d

    from colonmatch.io.trajectory import read_tum

    rec = _recon_dir(tmp_path / "recon")
    r = CliRunner().invoke(app, ["crop", str(rec), "--out", str(tmp_path / "crop")])
    assert r.exit_code == 0, r.output
    want = crop_view(o3d.io.read_point_cloud(str(rec / "cloud.ply")), read_tum(rec / "poses.txt")[1])
    got = load_crop(tmp_path / "crop")
    np.testing.assert_array_equal(np.asarray(got.cloud.points), np.asarray(want.cloud.points))
    np.testing.assert_array_equal(np.asarray(got.cloud.normals), np.asarray(want.cloud.normals))
    assert (got.radius, got.radius_rule, got.settings) == (want.radius, "ratio", CropSettings())
    assert f"{want.n_points} points within {want.radius:.3g}" in r.output

    r = CliRunner().invoke(app, ["crop", str(rec), "--out", str(tmp_path / "crop"), "--radius", "8"])
    assert r.exit_code != 0 and "not empty" in str(r.exception)
    r = CliRunner().invoke(app, ["crop", str(rec), "--out", str(tmp_path / "crop"), "--radius", "8",
                                 "--overwrite"])
    assert r.exit_code == 0, r.output
    assert (load_crop(tmp_path / "crop").radius, load_crop(tmp_path / "crop").radius_rule) == (8.0, "given")


def test_cli_crop_takes_the_radius_of_the_ctc_patches(tmp_path):
    from colonmatch.ctc import PatchSet, write_patches

    rec = _recon_dir(tmp_path / "recon")
    (tmp_path / "ctc").mkdir()
    write_patches(tmp_path / "ctc", PatchSet(
        centers_mm=np.zeros((1, 3)), normals=np.array([[0.0, 0, 1]]), labels=np.array(["wall"]),
        polyp_ids=np.array([-1]), offsets=np.array([0, 3]), points_mm=np.eye(3, dtype=np.float32),
        all_point_normals=np.tile(np.float32([0, 0, 1]), (3, 1)), radius_mm=7.5, settings_json="{}"))
    r = CliRunner().invoke(app, ["crop", str(rec), "--out", str(tmp_path / "crop"),
                                 "--ctc", str(tmp_path / "ctc")])
    assert r.exit_code == 0, r.output
    assert "CTC patch radius" in r.output
    got = load_crop(tmp_path / "crop")
    assert (got.radius, got.radius_rule) == (7.5, "given")


def test_cli_radius_and_ctc_together_is_exit_2(tmp_path, monkeypatch, capsys):
    from colonmatch.cli import main

    rec = _recon_dir(tmp_path / "recon")
    args = ["crop", str(rec), "--out", str(tmp_path / "crop"), "--radius", "5", "--ctc", str(tmp_path)]
    r = CliRunner().invoke(app, args)
    assert isinstance(r.exception, InputError) and "not both" in str(r.exception)
    monkeypatch.setattr("sys.argv", ["colonmatch", *args])
    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "--radius/--ctc" in err[0]
    assert not (tmp_path / "crop").exists()

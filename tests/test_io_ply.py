"""The one PLY reader: what Open3D writes reads back exactly; a broken file is an error.

Open3D's own reader prints "Read PLY failed" on a truncated binary file and returns points
of uninitialised memory, so with it a cut cloud would be scored and named a polyp.
"""

from __future__ import annotations

import numpy as np
import pytest

from colonmatch.errors import InputError
from colonmatch.io.ply import read_ply, to_point_cloud, to_triangle_mesh


@pytest.fixture()
def cloud_ply(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(0)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.normal(size=(500, 3)) * 10))
    pcd.normals = o3d.utility.Vector3dVector(rng.normal(size=(500, 3)))
    path = tmp_path / "cloud.ply"
    o3d.io.write_point_cloud(str(path), pcd)
    return path, pcd


def test_open3d_cloud_reads_back_exactly(cloud_ply):
    import open3d as o3d

    path, pcd = cloud_ply
    ply = read_ply(path)
    assert ply.points.dtype == np.float64 and len(ply.faces) == 0
    assert np.array_equal(ply.points, np.asarray(pcd.points))
    assert np.array_equal(ply.normals, np.asarray(pcd.normals))
    back = to_point_cloud(ply)
    assert np.array_equal(np.asarray(back.points), np.asarray(o3d.io.read_point_cloud(str(path)).points))


def test_open3d_mesh_reads_back_exactly(tmp_path):
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_sphere(5.0, resolution=8)
    mesh.compute_vertex_normals()
    o3d.io.write_triangle_mesh(str(tmp_path / "m.ply"), mesh)
    m = to_triangle_mesh(read_ply(tmp_path / "m.ply"))
    assert np.array_equal(np.asarray(m.vertices), np.asarray(mesh.vertices))
    assert np.array_equal(np.asarray(m.triangles), np.asarray(mesh.triangles))


@pytest.mark.parametrize("cut, message", [
    (lambda b: b[: len(b) - 7], "truncated"),                    # cut inside the last vertex
    (lambda b: b[: b.index(b"end_header") + 11], "truncated"),     # header only
    (lambda b: b + b"\0" * 24, "bytes after the last element"),
    (lambda b: b.replace(b"element vertex 500", b"element vertex 900"), "truncated"),
    (lambda b: b"PK\x03\x04" + b[4:], "not a PLY"),
    (lambda b: b.replace(b"property double x", b"property quad x"), "unknown PLY property"),
])
def test_a_broken_cloud_is_named(cloud_ply, tmp_path, cut, message):
    path, _ = cloud_ply
    bad = tmp_path / "bad.ply"
    bad.write_bytes(cut(path.read_bytes()))
    with pytest.raises(InputError, match=f"bad.ply.*{message}"):
        read_ply(bad)


def test_score_cli_refuses_a_truncated_cloud_and_writes_nothing(cloud_ply, tmp_path, capsys):
    import sys

    from colonmatch.cli import main

    path, _ = cloud_ply
    cut = tmp_path / "cut.ply"
    cut.write_bytes(path.read_bytes()[:-100])
    (tmp_path / "ctc").mkdir()
    argv = sys.argv
    sys.argv = ["colonmatch", "score", str(cut), str(tmp_path / "ctc"), "--out", str(tmp_path / "o")]
    try:
        with pytest.raises(SystemExit) as e:
            main()
    finally:
        sys.argv = argv
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cut.ply" in err[0] and "truncated" in err[0]
    assert not (tmp_path / "o").exists()

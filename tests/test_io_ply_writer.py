"""The PLY writer (colonmatch/io/ply.py): Open3D's bytes for Open3D's objects (cloud.ply and
colon.ply keep their bytes), and a round trip through the reader."""

from __future__ import annotations

import numpy as np
import pytest

from colonmatch.io.ply import read_ply, write_cloud, write_mesh, write_ply

o3d = pytest.importorskip("open3d")


def test_clouds_are_written_as_open3d_writes_them(tmp_path):
    rng = np.random.default_rng(0)
    for k in range(6):
        n = int(rng.integers(1, 800))
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.normal(0, 40, (n, 3))))
        if k % 3:
            pcd.normals = o3d.utility.Vector3dVector(rng.normal(size=(n, 3)))
        if k % 2:
            c = rng.uniform(0, 1, (n, 3))
            c[: n // 2] = (rng.integers(0, 255, (n // 2, 3)) + 0.5) / 255   # ties round up
            pcd.colors = o3d.utility.Vector3dVector(c)
        o3d.io.write_point_cloud(str(tmp_path / "o3d.ply"), pcd)
        write_cloud(tmp_path / "ours.ply", pcd)
        assert (tmp_path / "ours.ply").read_bytes() == (tmp_path / "o3d.ply").read_bytes(), k


def test_meshes_are_written_as_open3d_writes_them(tmp_path):
    for k in range(4):
        mesh = o3d.geometry.TriangleMesh.create_sphere(radius=12.0, resolution=8 + 4 * k)
        if k % 2:
            mesh.compute_vertex_normals()
        if k == 3:
            mesh.vertex_colors = o3d.utility.Vector3dVector(
                np.random.default_rng(k).uniform(0, 1, (len(mesh.vertices), 3)))
        o3d.io.write_triangle_mesh(str(tmp_path / "o3d.ply"), mesh, write_ascii=False)
        write_mesh(tmp_path / "ours.ply", mesh)
        assert (tmp_path / "ours.ply").read_bytes() == (tmp_path / "o3d.ply").read_bytes(), k


@pytest.mark.parametrize("float_type, dtype", [("double", np.float64), ("float", np.float32)])
def test_write_then_read_gives_the_arrays_back(tmp_path, float_type, dtype):
    rng = np.random.default_rng(1)
    P, N = rng.normal(size=(30, 3)), rng.normal(size=(30, 3))
    F = rng.integers(0, 30, (12, 3))
    C = rng.integers(0, 256, (30, 3)).astype(np.uint8)
    path = tmp_path / "m.ply"
    write_ply(path, P, N, F, colors=C, comments=("SPACE=LPS", "made by a test"),
              float_type=float_type)
    got = read_ply(path)
    np.testing.assert_array_equal(got.points, P.astype(dtype))
    np.testing.assert_array_equal(got.normals, N.astype(dtype))
    np.testing.assert_array_equal(got.faces, F)
    np.testing.assert_array_equal(got.colors, C)
    head = path.read_bytes().split(b"end_header")[0].decode()
    assert head.splitlines()[2:4] == ["comment SPACE=LPS", "comment made by a test"]
    write_ply(tmp_path / "c.ply", P)
    cloud = read_ply(tmp_path / "c.ply")
    assert cloud.normals is None and len(cloud.faces) == 0
    with pytest.raises(ValueError, match="float_type"):
        write_ply(tmp_path / "x.ply", P, float_type="half")

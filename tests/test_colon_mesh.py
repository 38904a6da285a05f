"""The colon mesh (colonmatch/ctc/mesh.py): distances, closest points, inside and rays against
a cube of known geometry, and the same answers as Open3D's own scene of the legacy mesh (the
matcher's and the CTC stage's numbers come from it)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from colonmatch.ctc.mesh import ColonMesh
from colonmatch.errors import InputError


def _cube(h: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """A closed cube [-h, h]^3, outward-wound triangles."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_box(2 * h, 2 * h, 2 * h).translate((-h, -h, -h))
    return np.asarray(m.vertices), np.asarray(m.triangles)


def test_distances_closest_points_and_inside_of_a_cube():
    V, F = _cube(10.0)
    colon = ColonMesh(V, F)
    P = np.array([[0, 0, 13.0],       # 3 mm above a face
                  [0, 0, 5.0],        # inside: 5 mm from the nearest face
                  [13, 14, 0],        # beside an edge: sqrt(3² + 4²)
                  [11, 12, 13.0]])    # beyond a corner: sqrt(1 + 4 + 9)
    d = colon.distance(P)
    assert d.dtype == np.float64
    np.testing.assert_allclose(d, [3.0, 5.0, 5.0, np.sqrt(14.0)], atol=1e-5)
    Q, dq = colon.closest_points(P[None])              # any leading shape
    assert Q.shape == (1, 4, 3) and dq.shape == (1, 4)
    np.testing.assert_allclose(Q[0], [[0, 0, 10], [0, 0, 10], [10, 10, 0], [10, 10, 10]], atol=1e-5)
    np.testing.assert_allclose(dq[0], d, atol=1e-5)
    np.testing.assert_array_equal(colon.inside(P.reshape(2, 2, 3)), [[False, True], [False, False]])
    assert colon.distance(np.zeros((0, 3))).shape == (0,)


def test_rays_hit_the_first_wall():
    colon = ColonMesh(*_cube(10.0))
    ans = colon.cast_rays(np.zeros(3), np.array([[0, 0, 1.0], [0, 0, 2.0], [1.0, 1, 0]]))
    np.testing.assert_allclose(ans["t_hit"], [10.0, 5.0, 10.0], rtol=1e-6)
    np.testing.assert_allclose(np.abs(ans["primitive_normals"][0]), [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(colon.first_hit([0, 0, -30.0], [0, 0, 1.0]), [0, 0, -10], atol=1e-5)
    assert colon.first_hit([0, 0, 30.0], [0, 0, 1.0]) is None       # away from the cube


def test_answers_equal_open3ds_scene_of_the_legacy_mesh():
    """The matcher built its scene from the legacy mesh; ColonMesh from float32 arrays."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_torus(40.0, 12.0, 60, 30)
    rng = np.random.default_rng(0)
    mesh.vertices = o3d.utility.Vector3dVector(np.asarray(mesh.vertices)
                                               + rng.normal(0, 0.3, (len(mesh.vertices), 3)))
    reference = o3d.t.geometry.RaycastingScene()
    reference.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    colon = ColonMesh.from_open3d(mesh)
    P = rng.uniform(-60, 60, (20000, 3))
    q = o3d.core.Tensor(P.astype(np.float32))
    Q, d = colon.closest_points(P, chunk=3000)
    np.testing.assert_array_equal(Q, reference.compute_closest_points(q)["points"].numpy())
    np.testing.assert_array_equal(d, np.linalg.norm(Q - P, axis=-1))
    assert np.array_equal(colon.inside(P), reference.compute_signed_distance(q).numpy() < 0)
    D = rng.normal(size=(20000, 3))
    got = colon.cast_rays(P, D)
    want = reference.cast_rays(o3d.core.Tensor(np.concatenate([P, D], 1).astype(np.float32)))
    for k in ("t_hit", "primitive_ids", "primitive_uvs", "primitive_normals"):
        np.testing.assert_array_equal(got[k], want[k].numpy())


def test_the_scene_is_built_once_for_concurrent_first_queries():
    colon = ColonMesh(*_cube(10.0))
    scenes = []
    threads = [threading.Thread(target=lambda: scenes.append(colon.scene)) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len({id(s) for s in scenes}) == 1


@pytest.mark.parametrize("args, name", [
    ((np.zeros((0, 3)), np.zeros((0, 3), int)), "vertices"),
    ((np.zeros((4, 2)), [[0, 1, 2]]), "vertices"),
    ((np.zeros((4, 3)), np.zeros((0, 3), int)), "faces"),
    ((np.zeros((4, 3)), [[0, 1, 4]]), "faces"),
    ((np.zeros((4, 3)), [[0, 1, 2]], np.zeros((3, 3))), "vertex_normals"),
])
def test_bad_meshes_name_the_input(args, name):
    with pytest.raises(InputError, match=name):
        ColonMesh(*args)

"""The transform kernel (colonmatch/transforms.py): similarity parts, the registered camera,
quaternions. Known transforms are recovered; the shared functions evaluate the very
expressions the stages used before them (their bytes are fixed)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from colonmatch.transforms import (
    R_to_quat,
    T_from_tq,
    quat_to_R,
    registered_camera,
    similarity_parts,
    similarity_scale,
    tq_from_T,
)


def _similarities(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    s = rng.uniform(0.2, 5.0, n)
    T[:, :3, :3] = s[:, None, None] * Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.normal(0, 100, (n, 3))
    return T


def test_similarity_parts_recover_scale_rotation_and_translation():
    rng = np.random.default_rng(0)
    R = Rotation.random(50, random_state=1).as_matrix()
    s, t = rng.uniform(0.3, 3.0, 50), rng.normal(0, 50, (50, 3))
    T = np.tile(np.eye(4), (50, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = s[:, None, None] * R, t
    s_got, R_got, t_got = similarity_parts(T)
    np.testing.assert_allclose(s_got, s, rtol=1e-12)
    np.testing.assert_allclose(R_got, R, atol=1e-12)
    np.testing.assert_array_equal(t_got, t)
    for k in range(5):                                 # one at a time: scalars and (3, 3)
        sk, Rk, tk = similarity_parts(T[k])
        assert np.ndim(sk) == 0 and Rk.shape == (3, 3) and tk.shape == (3,)
        assert sk == s_got[k] and np.array_equal(Rk, R_got[k])
    t_got[0] = 0.0                                     # a copy, not a view of T
    assert T[0, 0, 3] == t[0, 0]


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_similarity_parts_are_the_stages_cube_root_of_the_determinant(dtype):
    """The bits the registration and the evaluation computed inline before."""
    T = _similarities(2000, 3).astype(dtype)
    T[::5, :3, :3] += np.float32(1e-3)                  # not exactly similarities
    s, R, t = similarity_parts(T)
    s_inline = np.cbrt(np.linalg.det(T[:, :3, :3]))
    assert s.dtype == dtype and R.dtype == dtype
    assert np.array_equal(s, s_inline)
    assert np.array_equal(R, T[:, :3, :3] / s_inline[:, None, None])
    assert np.array_equal(similarity_scale(T), s_inline)
    for A in T[:200]:
        assert similarity_scale(A) == np.cbrt(np.linalg.det(A[:3, :3]))
        assert np.array_equal(similarity_parts(A)[1], A[:3, :3] / np.cbrt(np.linalg.det(A[:3, :3])))


def test_registered_camera_moves_the_centre_like_a_point_and_drops_both_scales():
    T_ct_oc = _similarities(1, 4)[0]
    T_oc_cam = _similarities(1, 5)[0]                   # a camera pose that carries a scale
    T = registered_camera(T_ct_oc, T_oc_cam)
    s, R, _ = similarity_parts(T_ct_oc)
    _, R_cam, _ = similarity_parts(T_oc_cam)
    np.testing.assert_allclose(T[:3, 3], T_ct_oc[:3, :3] @ T_oc_cam[:3, 3] + T_ct_oc[:3, 3])
    np.testing.assert_allclose(T[:3, :3], R @ R_cam, atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)   # rigid
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    # A point ahead of the OC camera lands ahead of the CT camera, s times farther.
    p_cam = np.array([1.0, -2.0, 30.0])
    p_oc = T_oc_cam[:3, :3] / similarity_scale(T_oc_cam) @ p_cam + T_oc_cam[:3, 3]
    p_ct = T_ct_oc[:3, :3] @ p_oc + T_ct_oc[:3, 3]
    np.testing.assert_allclose(T[:3, :3].T @ (p_ct - T[:3, 3]), s * p_cam, rtol=1e-9)


def test_quaternions_round_trip_with_w_nonnegative_near_half_turns_too():
    rng = np.random.default_rng(6)
    q = rng.standard_normal((3000, 4))
    q[:1000, 3] *= 1e-7                                 # within a hair of 180 degrees
    q[1000:1500, 3] = 0.0                               # exactly 180 degrees
    for qi in q:
        R = quat_to_R(qi)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        back = R_to_quat(R)
        assert back[3] >= 0 and abs(np.linalg.norm(back) - 1) < 1e-12
        np.testing.assert_allclose(quat_to_R(back), R, atol=1e-12)
        # scipy agrees on the rotation (the hand code stays for its bits, see transforms.py).
        np.testing.assert_allclose(Rotation.from_quat(qi).as_matrix(), R, atol=1e-12)
    T = T_from_tq(np.array([1.0, 2.0, 3.0]), q[2000])
    t, qq = tq_from_T(T)
    np.testing.assert_array_equal(t, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(T_from_tq(t, qq), T, atol=1e-12)

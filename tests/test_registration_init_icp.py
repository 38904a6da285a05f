"""Shared multi-start initialisation and the Open3D ICP baselines recover known transforms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from colonmatch.registration.icp import ICPSettings, icp
from colonmatch.registration.init import (
    axis_rotation,
    initial_transforms,
    rotation_between,
    viewing_direction,
)
from colonmatch.transforms import apply_T, quat_to_R, rotation_angle_deg


def bump(n=700, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-15, 15, (n, 2))
    h = 4 * np.exp(-(u**2).sum(1) / 20)
    P = np.c_[u, h + 0.01 * u[:, 0] ** 2]
    g = np.c_[h[:, None] * (2 * u / 20), np.ones(n)]   # (-f_x, -f_y, 1) of z = f(x, y)
    g[:, 0] -= 0.02 * u[:, 0]
    return P, g / np.linalg.norm(g, axis=1, keepdims=True)


@settings(max_examples=20, deadline=None)
@given(q=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda v: np.linalg.norm(v) > 0.1), scale=st.floats(0.6, 1.8))
def test_one_start_lies_within_half_a_step_of_the_truth(q, scale):
    X, nX = bump()
    R = quat_to_R(np.array(q))
    T_sx = np.eye(4)
    T_sx[:3, :3] = R / scale
    Y, nY = apply_T(T_sx, X), nX @ R.T                 # the source is a scaled, turned copy
    T0 = initial_transforms(Y, X, source_dir=viewing_direction(Y, nY),
                            target_normal=viewing_direction(X, nX))
    assert T0.shape == (16, 4, 4)
    errs = [rotation_angle_deg(T[:3, :3] / np.cbrt(np.linalg.det(T[:3, :3])) @ R) for T in T0]
    assert min(errs) <= 180 / 8 + 1e-6                 # 8 turns: at most half a step off
    assert np.cbrt(np.linalg.det(T0[0][:3, :3])) == pytest.approx(scale, rel=1e-6)


def test_rotation_between_handles_opposite_vectors():
    a = np.array([0, 0, 1.0])
    np.testing.assert_allclose(rotation_between(a, -a) @ a, -a, atol=1e-12)


@pytest.mark.parametrize("kind", ["point", "plane", "gicp"])
def test_icp_recovers_a_small_offset(kind):
    """Rigid point-to-plane and GICP recover it; point-to-point with scaling drifts (the
    trial's scale collapse): its scale shrinks to about 0.93 on this bump."""
    X, nX = bump(900, 1)
    rng = np.random.default_rng(2)
    Y = X[rng.choice(900, 500, replace=False)]
    T_true = np.eye(4)
    T_true[:3, :3] = axis_rotation(np.array([0.0, 0.0, 1.0]), 0.15)
    T_true[:3, 3] = [1.0, -0.5, 0.3]
    Y = apply_T(np.linalg.inv(T_true), Y)             # target <- source is T_true
    T, _, _, fit, _ = icp(X, nX, Y, np.eye(4)[None], max_distance_mm=4.0,
                          settings=ICPSettings(kind=kind))
    err = np.abs(apply_T(T, Y) - apply_T(T_true, Y)).max()
    if kind == "point":
        assert 0.85 < np.cbrt(np.linalg.det(T[:3, :3])) < 1.0 and err < 5.0
    else:
        assert err < 0.3
    assert fit > 0.95


def test_a_diverged_icp_run_keeps_its_start(monkeypatch):
    """A run that returns a non-finite transform (a collapsed scale) is a failed start: the
    result is the start pose, finite, and it matches nothing."""
    import open3d as o3d

    class Diverged:
        transformation = np.full((4, 4), np.nan)
        fitness, inlier_rmse = 0.7, 0.1

    monkeypatch.setattr(o3d.pipelines.registration, "registration_icp",
                        lambda *a, **k: Diverged())
    X, nX = bump(300, 1)
    T0 = np.eye(4)
    T0[:3, 3] = [0.5, 0.0, 0.0]
    T, _, _, fit, b = icp(X, nX, X[:100], T0[None], max_distance_mm=4.0,
                          settings=ICPSettings(kind="point"))
    np.testing.assert_array_equal(T, T0)
    assert fit == 0.0 and b == 0

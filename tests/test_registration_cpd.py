"""Rigid CPD: agreement with pycpd 2.0.0, recovery of known similarities, fixed scale."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from colonmatch.registration.cpd import (
    CPDSettings,
    Normalization,
    _e_step,
    cpd_iterate,
    cpd_rigid,
    state_from_T,
)
from colonmatch.registration.init import axis_rotation
from colonmatch.registration.pycpd_ref import pycpd_rigid
from colonmatch.transforms import apply_T


def bump_surface(n: int, seed: int) -> np.ndarray:
    """(n, 3) a wall patch with a polyp-like bump, 15 mm across."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-15, 15, (n, 2))
    z = 4 * np.exp(-(u**2).sum(1) / 20) + 0.02 * u[:, 0] ** 2
    return np.c_[u, z]


def similarity(angle_deg: float, axis, scale: float, t) -> np.ndarray:
    T = np.eye(4)
    a = np.asarray(axis, float)
    T[:3, :3] = scale * axis_rotation(a / np.linalg.norm(a), np.radians(angle_deg))
    T[:3, 3] = t
    return T


@pytest.fixture(scope="module")
def pair():
    rng = np.random.default_rng(1)
    X = bump_surface(400, 0)
    T_true = similarity(30, [0.3, 0.2, 1], 1.4, [5, -3, 2])          # target <- source
    Y = apply_T(np.linalg.inv(T_true), X[rng.choice(400, 300, replace=False)])
    Y += rng.normal(0, 0.05, Y.shape)
    return X, Y, T_true


@pytest.mark.parametrize("iterations", [1, 10, 40])
def test_sigma2_matches_pycpd_iteration_by_iteration(pair, iterations):
    X, Y, _ = pair
    nx, ny = Normalization.of(X), Normalization.of(Y)
    Xn, Yn = nx.apply(X), ny.apply(Y)
    start = state_from_T(np.eye(4), Xn, Yn)
    ours = cpd_iterate(Xn, Yn, start, CPDSettings(tol=0.0, max_iterations=iterations))
    from pycpd import RigidRegistration

    ref = RigidRegistration(X=Xn, Y=Yn, sigma2=float(start.sigma2[0]), w=0.1, tolerance=0.0,
                            max_iterations=iterations)
    ref.register()
    assert ours.sigma2[0] == pytest.approx(ref.sigma2, rel=1e-3)
    assert ours.s[0] == pytest.approx(ref.s, rel=1e-4)
    np.testing.assert_allclose(ours.R[0], ref.R.T, atol=1e-4)      # pycpd: row vectors


def test_converged_sigma_matches_pycpd_from_a_far_start(pair):
    """Same inputs, same (120 deg off) start: pycpd rejects R >= 91 deg, so the start is
    applied to Y beforehand -- the wrapper does that; sigma2 agrees at convergence."""
    X, Y, T_true = pair
    T0 = T_true @ similarity(60, [0, 0, 1], 1.0, [0, 0, 0])
    T_ours, sig_ours, st_ours = cpd_rigid(X, Y, T_init=T0, settings=CPDSettings(tol=1e-9))
    T_ref, sig_ref, _ = pycpd_rigid(X, Y, T_init=T0, tolerance=1e-10, max_iterations=150)
    assert sig_ours[0] ** 2 == pytest.approx(sig_ref[0] ** 2, rel=1e-3)
    np.testing.assert_allclose(T_ours[0], T_ref[0], atol=5e-3)   # mm
    assert st_ours.converged[0]


def test_recovers_a_known_similarity(pair):
    X, Y, T_true = pair
    T, sigma, state = cpd_rigid(X, Y)
    P = apply_T(T_true, Y)
    assert np.abs(apply_T(T[0], Y) - P).max() < 0.1                 # mm
    assert np.cbrt(np.linalg.det(T[0][:3, :3])) == pytest.approx(1.4, rel=2e-3)
    assert sigma[0] < 0.3                                           # noise 0.05 x 1.4 + gaps
    assert state.converged[0]


def test_fixed_scale_keeps_the_start_scale_and_recovers_the_rotation():
    rng = np.random.default_rng(2)
    X = bump_surface(800, 3)
    T_true = similarity(25, [1, 0.5, 0.2], 1.0, [2, 1, -1])
    Y = apply_T(np.linalg.inv(T_true), X[rng.choice(800, 500, replace=False)])
    T, sigma, _ = cpd_rigid(X, Y, settings=CPDSettings(scale=False))
    # Normalisation makes both clouds unit-RMS: a fixed normalised scale of 1 is the RMS ratio,
    # so start from the true metric scale instead and check it is kept.
    T2, sigma2, _ = cpd_rigid(X, Y, T_init=similarity(0, [0, 0, 1], 1.0, X.mean(0) - Y.mean(0)),
                              settings=CPDSettings(scale=False))
    assert np.cbrt(np.linalg.det(T2[0][:3, :3])) == pytest.approx(1.0, abs=1e-9)
    assert np.abs(apply_T(T2[0], Y) - apply_T(T_true, Y)).max() < 0.05
    assert sigma2[0] < 0.3


def test_fixed_scale_sigma2_is_the_closed_form_with_factor_two():
    """sigma2 = (xPx - 2 s tr(A^T R) + s^2 yPy) / (Np D), computed densely in float64."""
    rng = np.random.default_rng(4)
    X, Y = rng.normal(size=(60, 3)), rng.normal(size=(40, 3))
    s2, w, s = 0.7, 0.1, 1.0
    st = cpd_iterate(X, Y, state_from_T(np.eye(4), X, Y, [s2]), CPDSettings(scale=False, w=w),
                     max_iterations=1)
    d2 = ((X[None] - Y[:, None]) ** 2).sum(2)
    K = np.exp(-d2 / (2 * s2))
    c = (2 * np.pi * s2) ** 1.5 * w / (1 - w) * 40 / 60
    P = K / (K.sum(0) + c)
    Np = P.sum()
    mx, my = X.T @ P.sum(0) / Np, Y.T @ P.sum(1) / Np
    A = (X - mx).T @ P.T @ (Y - my)
    U, _, Vt = np.linalg.svd(A)
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    xPx = (P.sum(0) * ((X - mx) ** 2).sum(1)).sum()
    yPy = (P.sum(1) * ((Y - my) ** 2).sum(1)).sum()
    expected = (xPx - 2 * s * np.trace(A.T @ R) + s * s * yPy) / (Np * 3)
    assert st.sigma2[0] == pytest.approx(expected, rel=1e-5)
    np.testing.assert_allclose(st.R[0], R, atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), log_s2=st.floats(-3, 1), w=st.floats(0.0, 0.5))
def test_float32_e_step_matches_dense_float64(seed, log_s2, w):
    rng = np.random.default_rng(seed)
    X, TY = rng.normal(size=(50, 3)), rng.normal(size=(2, 30, 3))
    s2 = np.array([np.exp(log_s2), 2 * np.exp(log_s2)])
    Xa = np.vstack([X.T, np.ones((1, 50))]).astype(np.float32)
    work = np.empty(2 * 30 * 50, np.float32)
    P1, Pt1, PX, L = _e_step(Xa, (X**2).sum(1), TY, s2, w, -80.0, X.astype(np.float32), work)
    for b in range(2):
        d2 = ((X[None] - TY[b][:, None]) ** 2).sum(2)
        E = -d2 / (2 * s2[b])
        c = (2 * np.pi * s2[b]) ** 1.5 * w / (1 - w) * 30 / 50
        m = E.max(0)
        den = np.exp(E - m).sum(0) + c * np.exp(-m)
        P = np.exp(E - m) / den
        np.testing.assert_allclose(P1[b], P.sum(1), rtol=2e-3, atol=1e-6)
        np.testing.assert_allclose(Pt1[b], P.sum(0), rtol=2e-3, atol=1e-6)
        L_ref = -(np.log(den) + m).sum() + 1.5 * 50 * np.log(s2[b])
        assert L[b] == pytest.approx(L_ref, rel=1e-4, abs=1e-2)


def test_callback_sees_every_iteration(pair):
    X, Y, _ = pair
    seen = []
    _, _, state = cpd_rigid(X, Y, settings=CPDSettings(max_iterations=7, tol=0.0),
                            callback=lambda it, s: seen.append((it, float(s.sigma2[0]))))
    assert [i for i, _ in seen] == list(range(7))
    assert state.n_iterations[0] == 7
    assert seen[-1][1] < seen[0][1]


def test_batched_starts_equal_separate_runs(pair):
    X, Y, T_true = pair
    T0 = np.stack([T_true @ similarity(a, [0, 0, 1], 1.0, [0, 0, 0]) for a in (0, 40, 170)])
    fixed = CPDSettings(tol=0.0, max_iterations=30)
    T_b, sig_b, _ = cpd_rigid(X, Y, T_init=T0, settings=fixed)
    for k in range(3):
        T_k, sig_k, _ = cpd_rigid(X, Y, T_init=T0[k], settings=fixed)
        assert sig_b[k] == pytest.approx(sig_k[0], rel=1e-3)   # float32 summation order
        np.testing.assert_allclose(T_b[k], T_k[0], atol=1e-3)

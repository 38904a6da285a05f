"""Metric clouds: with ``resolve_score_settings(metric=True)`` no method changes the scale.

A cloud in mm (given poses) must come out of every method with det(R)^(1/3) = 1 on every
patch; pycpd 2.0.0 has no switch for it, so its fixed-scale mode is checked against ours.
"""

from __future__ import annotations

import numpy as np
import pytest

from colonmatch.registration.cpd import CPDSettings, cpd_rigid
from colonmatch.registration.init import axis_rotation, viewing_direction
from colonmatch.registration.methods import METHOD_NAMES, Problem, get_method
from colonmatch.registration.pycpd_ref import pycpd_rigid
from colonmatch.registration.settings import ScoreSettings, resolve_score_settings
from colonmatch.registration.surface import Surface
from colonmatch.transforms import apply_T
from tests.fixtures.synthetic.colon import cut_oc_view, extract_patches, synthetic_colon


def scale_of(T: np.ndarray) -> np.ndarray:
    return np.cbrt(np.linalg.det(np.asarray(T)[..., :3, :3]))


@pytest.fixture(scope="module")
def metric_problem():
    colon = synthetic_colon(3, length_mm=110.0, n_polyps=2)
    patches = extract_patches(colon, n_patches=8, radius_mm=15.0)
    view = cut_oc_view(colon.mesh, colon.polyp_centers[0], colon.polyp_normals[0], seed=5,
                       n_points=400, polyp=0, scale_range=(1.0, 1.0))
    assert scale_of(view.T_ct_oc) == pytest.approx(1.0, abs=1e-12)     # the cloud is in mm
    settings = resolve_score_settings(ScoreSettings(progress=False), metric=True)
    return Problem(view.points, viewing_direction(view.points, view.normals), patches,
                   Surface(colon.mesh), settings, faces_camera=True)


def test_the_shared_starts_keep_scale_one(metric_problem):
    for T in metric_problem.starts:
        np.testing.assert_allclose(scale_of(T), 1.0, rtol=0, atol=1e-9)


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_every_method_keeps_scale_one_on_every_patch(metric_problem, method):
    results = get_method(method).run(metric_problem)
    assert len(results) == metric_problem.n
    s = scale_of([r.T_target_source for r in results])
    np.testing.assert_allclose(s, 1.0, rtol=0, atol=1e-9, err_msg=method)


def test_pycpd_fixed_scale_agrees_with_ours():
    """pycpd's fixed-scale subclass and our CPD (scale=False), from one metric start 20 deg
    off: both keep scale 1 and converge to the same sigma and transform."""
    rng = np.random.default_rng(3)
    u = rng.uniform(-15, 15, (600, 2))
    X = np.c_[u, 4 * np.exp(-(u**2).sum(1) / 20) + 0.02 * u[:, 0] ** 2]
    T_true = np.eye(4)
    T_true[:3, :3] = axis_rotation(np.array([0.6, 0.0, 0.8]), np.radians(25))
    T_true[:3, 3] = [3, -2, 1]
    Y = apply_T(np.linalg.inv(T_true), X[rng.choice(600, 400, replace=False)])
    Y += rng.normal(0, 0.05, Y.shape)
    T0 = T_true.copy()
    T0[:3, :3] = axis_rotation(np.array([0.0, 0.0, 1.0]), np.radians(20)) @ T_true[:3, :3]
    T_ours, sig_ours, _ = cpd_rigid(X, Y, T_init=T0, settings=CPDSettings(scale=False, tol=1e-9))
    T_ref, sig_ref, _ = pycpd_rigid(X, Y, T_init=T0, tolerance=1e-10, max_iterations=150,
                                    scale=False)
    assert abs(scale_of(T_ref[0]) - 1) < 1e-9 and abs(scale_of(T_ours[0]) - 1) < 1e-9
    assert sig_ref[0] ** 2 == pytest.approx(sig_ours[0] ** 2, rel=1e-3)
    np.testing.assert_allclose(T_ref[0], T_ours[0], atol=5e-3)          # mm
    assert np.abs(apply_T(T_ref[0], Y) - apply_T(T_true, Y)).max() < 0.2

"""ATE as evo computes it (``evo_ape tum GT EST --align --correct_scale``), without evo.

tests/data/evo holds TUM pairs and the figures evo 1.38.1 gave for them (written by
tests/data/evo/make_fixtures.py, which says how): a phantom's truth against its tracked,
scale-free poses; against a similarity-moved, noisy, jittered copy with rows dropped; a
100 Hz truth against 30 fps estimates; a sparse truth against a dense estimate with holes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from colonmatch.errors import InputError
from colonmatch.io.trajectory import read_tum
from colonmatch.recon.evaluate import (
    absolute_trajectory_error,
    align_trajectory,
    ape_translation,
    ape_tum,
    apply_similarity,
    associate_by_time,
)

DATA = Path(__file__).parent / "data" / "evo"
EVO = json.loads((DATA / "evo.json").read_text(encoding="utf-8"))


@pytest.mark.parametrize("name", sorted(EVO))
def test_ape_equals_evos_figures(name):
    evo = EVO[name]
    r = ape_tum(DATA / f"{name}_gt.txt", DATA / f"{name}_est.txt")
    assert r.n_pairs == evo["n_pairs"]
    for stat, value in evo["stats"].items():       # rmse, mean, median, std, min, max, sse
        assert getattr(r, stat) == pytest.approx(value, rel=1e-9, abs=1e-12), stat
    np.testing.assert_allclose(r.S_ref_est, evo["alignment_sim3"], rtol=0, atol=1e-9)
    # evo's stored stamps are those of the pairs, from the estimate (the fixture with a
    # 100 Hz truth pairs estimates at 30 fps: 25 ms-late start, not on the truth's stamps).
    t_est, _ = read_tum(DATA / f"{name}_est.txt")
    np.testing.assert_allclose(t_est[r.est_indices], evo["timestamps"], atol=1e-9)


def test_index_matched_ate_is_evos():
    """absolute_trajectory_error (the pipeline's and benchmarks' call) gives evo's RMSE."""
    _, T_gt = read_tum(DATA / "phantom_tracked_gt.txt")
    _, T_est = read_tum(DATA / "phantom_tracked_est.txt")
    ate, path = absolute_trajectory_error(T_est, T_gt)
    assert ate == pytest.approx(EVO["phantom_tracked"]["stats"]["rmse"], rel=1e-9)
    assert path == pytest.approx(np.linalg.norm(np.diff(T_gt[:, :3, 3], axis=0), axis=1).sum())
    # The fit on centres alone is the least-squares one: never above the old centres-and-axes
    # fit (which still moves the cloud in evaluate_case).
    S = align_trajectory(T_est, T_gt)
    old = np.sqrt(np.mean(np.sum((apply_similarity(S, T_est)[:, :3, 3] - T_gt[:, :3, 3])**2, 1)))
    assert ate <= old + 1e-12


def test_association_follows_evo():
    ref = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    est = np.array([0.005, 0.104, 0.2111, 0.35])
    # The estimate is shorter: each estimate takes the nearest truth within 10 ms.
    i_ref, i_est = associate_by_time(ref, est)
    np.testing.assert_array_equal(i_ref, [0, 1])
    np.testing.assert_array_equal(i_est, [0, 1])
    # An exact tie goes to the earlier stamp; the time offset is added to the estimate.
    i_ref, i_est = associate_by_time(np.array([0.0, 0.02]), np.array([0.01]), t_max_diff=0.01)
    np.testing.assert_array_equal(i_ref, [0])
    i_ref, i_est = associate_by_time(ref, est - 1.0, t_offset_s=1.0)
    np.testing.assert_array_equal(i_est, [0, 1])
    with pytest.raises(InputError, match="no matching timestamps within 0.01 s"):
        associate_by_time(ref, est + 5.0)


def test_ape_options():
    rng = np.random.default_rng(1)
    p = rng.normal(0, 20, (30, 3))
    R = Rotation.from_euler("xyz", [20, -40, 70], degrees=True).as_matrix()
    moved = 0.25 * p @ R.T + [3.0, 4.0, 5.0]
    assert ape_translation(p, moved).rmse == pytest.approx(0.0, abs=1e-10)
    assert ape_translation(p, moved).scale == pytest.approx(4.0)
    # Rigid alignment only (--align): the scale stays, so the error does not vanish.
    assert ape_translation(p, moved, correct_scale=False).rmse > 1.0
    # No alignment: the plain distances.
    r = ape_translation(p, p + [0.0, 3.0, 4.0], align=False, correct_scale=False)
    assert r.rmse == pytest.approx(5.0) and r.max == pytest.approx(5.0)
    # Scale only (evo's --correct_scale without --align).
    r = ape_translation(p, 0.5 * p, align=False, correct_scale=True)
    assert r.scale == pytest.approx(2.0) and r.rmse == pytest.approx(0.0, abs=1e-10)
    with pytest.raises(InputError, match="all at one position"):
        ape_translation(np.zeros((4, 3)), np.ones((4, 3)))
    # Positions on one line (evo refuses them) have a unique figure.
    line = np.outer(np.arange(5.0), [1.0, 2.0, 0.5])
    assert ape_translation(line, 3 * line[:, [2, 0, 1]] + 1).rmse == pytest.approx(0, abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), scale=st.floats(0.01, 100.0))
def test_a_similar_copy_has_no_error(seed, scale):
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (12, 1, 1))
    T[:, :3, :3] = Rotation.random(12, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.normal(0, 30, (12, 3))
    S = np.eye(4)
    S[:3, :3] = scale * Rotation.random(random_state=seed + 1).as_matrix()
    S[:3, 3] = rng.normal(0, 100, 3)
    ate, _ = absolute_trajectory_error(apply_similarity(S, T), T)
    assert ate < 1e-9 * 30

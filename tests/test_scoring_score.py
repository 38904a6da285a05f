"""Scoring: the polyp is found, the score folder follows docs/formats.md, bad input fails."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from colonmatch.errors import InputError
from colonmatch.io.cloud import validate_cloud
from colonmatch.registration.methods import METHOD_NAMES, get_method
from colonmatch.registration.settings import ScoreSettings
from colonmatch.scoring import score, summarise_table
from colonmatch.scoring.store import load_score_dir, load_summary, write_score_dir
from tests.fixtures.synthetic.colon import cut_oc_view, extract_patches, synthetic_colon

FAST = ScoreSettings(progress=False)


@pytest.fixture(scope="module")
def case():
    colon = synthetic_colon(3, length_mm=110.0, n_polyps=2)
    patches = extract_patches(colon, n_patches=40, radius_mm=15.0)
    view = cut_oc_view(colon.mesh, colon.polyp_centers[0], colon.polyp_normals[0], seed=5,
                       n_points=800, polyp=0)
    return colon, patches, view


@pytest.fixture(scope="module")
def table(case):
    colon, patches, view = case
    return score(view.points, patches, methods=("matcher", "cpd"), surface=colon.mesh,
                 normals=view.normals, settings=FAST)


@pytest.mark.parametrize("method", ["matcher", "cpd"])
def test_the_viewed_polyp_ranks_first(table, case, method):
    _, patches, view = case
    m = table[method]
    assert m.rank[view.polyp] == 1
    summary = summarise_table(table)[method]
    assert summary.which_polyp.polyp_id == view.polyp
    assert summary.best_patch.patch_id == view.polyp
    assert 0 < summary.best_patch.probability <= 1


@pytest.mark.parametrize("method, tol_mm", [("matcher", 2.5), ("cpd", 1.0)])
def test_the_winning_transform_is_the_true_one(table, case, method, tol_mm):
    _, _, view = case
    from colonmatch.transforms import apply_T

    T = table[method].T_ct_oc[view.polyp]
    err = np.linalg.norm(apply_T(T, view.points) - apply_T(view.T_ct_oc, view.points), axis=1)
    assert np.median(err) < tol_mm                     # patch radius 15 mm, noise 0.25 mm


def test_matcher_finds_the_large_polyp_where_cpd_does_not(case):
    """The 17.6 mm polyp's view: plain CPD ranks its patch 5th; the matcher puts it above
    every wall patch. The 9 mm polyp's patch, 9.1 mm away, holds most of the large polyp (the
    two 15 mm balls overlap): its alignment lands on the true pose (0.8 mm) and ties with the
    large polyp's own (sigma within 2 %, either way round), so only that patch may be ahead."""
    colon, patches, _ = case
    view = cut_oc_view(colon.mesh, colon.polyp_centers[1], colon.polyp_normals[1], seed=5,
                       n_points=800, polyp=1)
    t = score(view.points, patches, methods=("matcher",), surface=colon.mesh,
              normals=view.normals, settings=FAST)
    m = t["matcher"]
    assert np.linalg.norm(patches.centers_mm[0] - patches.centers_mm[1]) < 10.0
    assert m.rank[1] <= 2 and m.rank[0] <= 2
    assert m.sigma[1] <= 1.02 * m.sigma.min()
    assert m.sigma[2:].min() > 1.2 * m.sigma[1]      # every wall patch well behind


def test_score_folder_follows_formats(table, tmp_path):
    write_score_dir(tmp_path, table)
    with open(tmp_path / "scores.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["patch_id", "method", "sigma", "rank", "sigma_over_min", "cx", "cy",
                             "cz", "label", "polyp_id", "fitness"]
    assert len(rows) == 2 * 40
    assert min(float(r["sigma_over_min"]) for r in rows if r["method"] == "cpd") == 1.0
    z = np.load(tmp_path / "transforms.npz")
    assert sorted(z.files) == ["cpd", "matcher"] and z["cpd"].shape == (40, 4, 4)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert set(s["methods"]) == {"matcher", "cpd"}
    assert s["settings"]["cpd"]["cpd"]["w"] == 0.1
    # Read back: the same σ, ranks, transforms and answers, exactly.
    back = load_score_dir(tmp_path)
    for m in table.methods:
        b = back[m.name]
        assert np.array_equal(b.sigma, m.sigma)
        assert (b.rank == m.rank).all() and np.array_equal(b.T_ct_oc, m.T_ct_oc)
        assert load_summary(tmp_path)[m.name] == summarise_table(table)[m.name]


def test_icp_baselines_share_the_table(case):
    colon, patches, view = case
    sub = dict(methods=("icp-point", "icp-plane"), surface=colon.mesh, normals=view.normals,
               settings=FAST)
    t = score(view.points, patches, **sub)
    for m in t.methods:
        assert np.isfinite(m.sigma).all() and (m.sigma >= 0).all()   # icp-point may collapse
        assert ((0 <= m.fitness) & (m.fitness <= 1)).all()


def test_unknown_method_lists_the_valid_ones():
    with pytest.raises(InputError) as e:
        get_method("cdp")
    for name in METHOD_NAMES:
        assert name in str(e.value)


@pytest.mark.parametrize("cloud, what", [
    (np.zeros((0, 3)), "empty"),
    (np.array([[0, 0, 0], [1, np.nan, 0]] * 10, float), "NaN"),
    (np.eye(3), "only 3 points"),
    (np.outer(np.arange(50.0), [1, 2, 3]), "collinear"),
])
def test_bad_clouds_raise_one_clear_error(cloud, what, case):
    _, patches, _ = case
    with pytest.raises(InputError, match=what):
        score(cloud, patches, settings=FAST)


def test_validate_accepts_open3d_clouds_with_normals(case):
    import open3d as o3d

    _, _, view = case
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(view.points))
    pcd.normals = o3d.utility.Vector3dVector(view.normals)
    P, n = validate_cloud(pcd)
    assert P.shape == view.points.shape and n is not None


@pytest.mark.slow
def test_pycpd_method_agrees_with_cpd_from_the_same_start():
    """pycpd runs from cpd's best coarse start only; where cpd's best start is that one, the
    converged sigma agrees (the stages differ: coarse-to-fine vs full resolution)."""
    colon = synthetic_colon(3, length_mm=110.0, n_polyps=2)
    patches = extract_patches(colon, n_patches=6, radius_mm=15.0)
    view = cut_oc_view(colon.mesh, colon.polyp_centers[0], colon.polyp_normals[0], seed=5,
                       n_points=400, polyp=0)
    from colonmatch.registration.init import viewing_direction
    from colonmatch.registration.methods import Problem
    from colonmatch.registration.surface import Surface

    problem = Problem(view.points, viewing_direction(view.points, view.normals), patches,
                      Surface(None, np.asarray(patches.points_mm, float)), FAST,
                      faces_camera=True)
    a, b = get_method("cpd").run(problem), get_method("pycpd").run(problem)
    same = [i for i in range(6) if a[i].start == b[i].start]
    assert len(same) >= 2
    rel = np.array([abs(a[i].sigma_mm / b[i].sigma_mm - 1) for i in same])
    # From one start the two can still end in different local optima (cpd's subsampled
    # coarse stage vs pycpd at full resolution): seen once at 8.5 %. Most agree closely.
    assert (rel < 0.02).sum() >= 2 and rel.max() < 0.10, rel

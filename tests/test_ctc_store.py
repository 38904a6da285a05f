"""Patch files round-trip, and the sampling and patch geometry on meshes with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from colonmatch.ctc import CTCSettings, PatchSet, load_patches, write_patches
from colonmatch.ctc.patches import farthest_point_centres, geodesic_patches
from colonmatch.ctc.sampling import poisson_disk_samples
from colonmatch.errors import InputError


def _grid_mesh(nx: int, ny: int, step: float):
    """A flat square mesh in the z = 0 plane, normals +z: (V, 3), (F, 3), (V, 3)."""
    x, y = np.meshgrid(np.arange(nx) * step, np.arange(ny) * step, indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], -1)
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V, F, np.tile([0.0, 0.0, 1.0], (len(V), 1))


def _hairpin(step: float = 0.5, gap: float = 3.0, length: float = 30.0, width: float = 20.0):
    """Two parallel sheets ``gap`` apart joined by a half cylinder at x = length: a fold."""
    n_arc = int(np.ceil(np.pi * gap / 2 / step))
    xs = np.arange(0.0, length + 1e-9, step)
    path = [(x, 0.0) for x in xs]
    path += [(length + gap / 2 * np.sin(t), gap / 2 - gap / 2 * np.cos(t))
             for t in np.linspace(0, np.pi, n_arc + 1)[1:]]
    path += [(x, gap) for x in xs[::-1][1:]]
    path = np.array(path)
    ys = np.arange(0.0, width + 1e-9, step)
    V = np.array([[px, y, pz] for px, pz in path for y in ys])
    nu, nv = len(path), len(ys)
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V, F, np.tile([0.0, 0.0, 1.0], (len(V), 1))


def test_poisson_disk_is_even_and_dense():
    V, F, N = _grid_mesh(81, 81, 0.5)   # 40 x 40 mm
    s = poisson_disk_samples(V, F, N, spacing_mm=1.0, rng=np.random.default_rng(0))
    gaps = cKDTree(s.points_mm).query(s.points_mm, k=2)[0][:, 1]
    assert gaps.min() >= 1.0 - 1e-9
    assert gaps.std() / gaps.mean() < 0.15
    # Nearly maximal: every point of the square is close to a sample (no holes).
    probe = np.random.default_rng(1).uniform(2, 38, (2000, 2))
    reach = cKDTree(s.points_mm[:, :2]).query(probe)[0]
    assert reach.max() < 1.3
    density = len(s.points_mm) / 1600.0
    assert 0.5 < density < 0.8          # maximal Poisson-disk sets: about 0.55-0.7 / r^2
    same = poisson_disk_samples(V, F, N, spacing_mm=1.0, rng=np.random.default_rng(0))
    assert np.array_equal(same.points_mm, s.points_mm)


def test_farthest_point_centres_keep_fixed_ones_and_spread():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(0, 100, (20000, 2)), np.zeros(20000)]
    fixed = np.array([[50.0, 50.0, 0.0]])
    idx = farthest_point_centres(pts, fixed, 50)
    assert len(idx) == 49 and len(set(idx.tolist())) == 49
    centres = np.concatenate([fixed, pts[idx]])
    nn = cKDTree(centres).query(centres, k=2)[0][:, 1]
    assert nn.std() / nn.mean() < 0.2
    assert np.min(np.linalg.norm(pts[idx] - fixed, axis=1)) > 0.5 * nn.mean()
    random_nn = cKDTree(pts[:50]).query(pts[:50], k=2)[0][:, 1]
    assert nn.std() / nn.mean() < 0.5 * random_nn.std() / random_nn.mean()


def test_geodesic_patch_does_not_cross_a_fold():
    V, F, N = _hairpin()
    s = poisson_disk_samples(V, F, N, spacing_mm=0.7, rng=np.random.default_rng(0))
    anchor = np.array([[10.0, 10.0, 0.0]])
    p = geodesic_patches(V, F, s, anchor, 8.0)
    pts = s.points_mm[p.sample_index]
    assert np.all(pts[:, 2] < 0.1)           # nothing from the sheet 3 mm above
    assert np.linalg.norm(pts - anchor, axis=1).max() == pytest.approx(8.0, abs=0.7)
    # On flat ground, the geodesic is the Euclidean distance, to a few percent.
    d_e = np.linalg.norm(pts - anchor, axis=1)
    assert np.all(p.geodesic_mm >= d_e - 0.3)
    far = d_e > 4.0
    assert np.median(p.geodesic_mm[far] / d_e[far]) < 1.04      # edges alone: 1.07
    # A patch centred near the fold's bend wraps around it, with both sheets.
    bend = geodesic_patches(V, F, s, np.array([[31.5, 10.0, 1.5]]), 6.0)
    z = s.points_mm[bend.sample_index][:, 2]
    assert z.min() < 0.1 and z.max() > 2.9


def _toy_patchset(n: int = 3) -> PatchSet:
    rng = np.random.default_rng(0)
    counts = np.array([5, 0, 7])[:n]
    offsets = np.concatenate([[0], np.cumsum(counts)])
    pts = rng.normal(size=(offsets[-1], 3)).astype(np.float32)
    return PatchSet(centers_mm=rng.normal(size=(n, 3)), normals=np.tile([0.0, 0.0, 1.0], (n, 1)),
                    labels=np.array(["polyp", "fold", "wall"][:n], "<U8"), polyp_ids=np.array([4, -1, -1][:n]),
                    offsets=offsets, points_mm=pts, all_point_normals=pts / np.linalg.norm(pts, axis=1)[:, None],
                    radius_mm=12.5, settings_json='{"n_patches": 3}')


def test_patchset_round_trip(tmp_path):
    ps = _toy_patchset()
    write_patches(tmp_path, ps)
    back = load_patches(tmp_path)
    assert len(back) == 3 and back.radius_mm == 12.5 and back.settings == CTCSettings(n_patches=3)
    for i in range(3):
        assert np.array_equal(back.points(i), ps.points(i))
        assert np.array_equal(back.point_normals(i), ps.point_normals(i))
    assert back.points(1).shape == (0, 3)
    assert list(back.labels) == ["polyp", "fold", "wall"] and list(back.polyp_ids) == [4, -1, -1]
    rows = (tmp_path / "patches.csv").read_text().splitlines()
    assert rows[1].split(",")[7:] == ["5", "polyp", "4"]
    assert load_patches(tmp_path / "patches.npz").offsets.tolist() == ps.offsets.tolist()


def test_corrupt_patch_arrays_are_refused(tmp_path):
    ps = _toy_patchset()
    write_patches(tmp_path, ps)
    with np.load(tmp_path / "patches.npz") as z:
        arrays = dict(z)
    arrays["offsets"] = np.array([0, 5, 4, 12])
    np.savez(tmp_path / "patches.npz", **arrays)
    with pytest.raises(InputError, match="offsets"):
        load_patches(tmp_path)
    arrays["offsets"] = ps.offsets
    arrays["labels"] = np.array(["polyp", "tumour", "wall"])
    np.savez(tmp_path / "patches.npz", **arrays)
    with pytest.raises(InputError, match="tumour"):
        load_patches(tmp_path)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.3, 3.0), st.integers(1, 400))
def test_independent_set_is_a_maximal_poisson_disk_set(seed, radius, n):
    from colonmatch.ctc.sampling import _maximal_independent_set

    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 10, (n, 3))
    keep = _maximal_independent_set(pts, radius, rng)
    tree = cKDTree(pts[keep])
    if len(keep) > 1:
        assert tree.query(pts[keep], k=2)[0][:, 1].min() >= radius
    # Maximal: every dropped point has a kept one closer than the radius.
    dropped = np.setdiff1d(np.arange(n), keep)
    if len(dropped):
        assert tree.query(pts[dropped])[0].max() < radius

"""CTC stage end to end on a synthetic torus colon whose wall is known analytically."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from colonmatch.ctc import (
    Annotations,
    CTCSettings,
    FoldAnnotation,
    PolypAnnotation,
    extract_ctc,
    load_ctc_record,
    load_patches,
)
from tests.fixtures.synthetic.torus_ct import (
    Torus,
    area_samples,
    make_volume,
    ring_centerline,
    rotation,
    true_distance_mm,
)

# Small enough for a few seconds a run; radius and spacing scaled to the 8 mm tube.
SETTINGS = CTCSettings(n_patches=80, patch_radius_mm=7.0, point_spacing_mm=0.6)
OBLIQUE = rotation([1.0, 2.0, 3.0], 0.7)
FLIPPED = np.diag([1.0, -1.0, 1.0]) @ rotation([0.0, 0.3, 1.0], 0.4)   # det < 0: a mirrored axis


def _torus(**kw) -> Torus:
    return Torus(centre_mm=np.array([12.0, -150.0, 340.0]), **kw)


def _polyp(torus: Torus) -> Annotations:
    return Annotations((PolypAnnotation(7, torus.polyp_base_mm, 2 * torus.polyp_radius_mm),))


@pytest.fixture(scope="module")
def oblique_run(tmp_path_factory):
    torus = _torus()
    ct = make_volume(torus, spacing_xyz=(0.7, 0.8, 1.0), direction=OBLIQUE)
    out = tmp_path_factory.mktemp("ctc") / "oblique"
    return torus, ct, extract_ctc(ct, out, settings=SETTINGS, annotations=_polyp(torus))


def _mesh_vertices(out_dir):
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(out_dir / "colon.ply"))
    return np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)


def test_surface_accuracy_under_oblique_direction_and_anisotropic_spacing(oblique_run):
    torus, _, result = oblique_run
    V, _ = _mesh_vertices(result.out_dir)
    d = true_distance_mm(torus, V)
    assert np.median(d) < 0.1
    assert np.percentile(d, 95) < 0.3


def test_mesh_normals_point_into_the_lumen(oblique_run):
    torus, _, result = oblique_run
    V, N = _mesh_vertices(result.out_dir)
    # One step along the normal goes deeper into the air: the signed distance falls.
    into_air = torus.signed_distance(V + 0.3 * N) < torus.signed_distance(V)
    assert into_air.mean() > 0.99
    ps = result.patches
    agree = [np.mean(torus.signed_distance(ps.points(i) + 0.3 * ps.point_normals(i))
                     < torus.signed_distance(ps.points(i).astype(float))) for i in range(0, len(ps), 10)]
    assert min(agree) > 0.95


def test_patch_points_lie_on_the_wall(oblique_run):
    torus, _, result = oblique_run
    d = true_distance_mm(torus, result.patches.points_mm.astype(float))
    assert np.median(d) < 0.1 and np.percentile(d, 95) < 0.3


def test_lumen_volume_matches_the_torus(oblique_run):
    torus, _, result = oblique_run
    v_torus = 2 * np.pi ** 2 * torus.R_mm * torus.r_mm ** 2 / 1000.0
    assert result.lumen_volume_ml == pytest.approx(v_torus, rel=0.03)


def test_polyp_patch_is_centred_on_the_polyp(oblique_run):
    torus, _, result = oblique_run
    ps = result.patches
    (k,) = np.flatnonzero(ps.labels == "polyp")
    assert ps.polyp_ids[k] == 7
    assert np.linalg.norm(ps.centers_mm[k] - torus.polyp_base_mm) < 1e-6
    # The patch grows from the wall above the base: its nearest point to the true apex is
    # within a point spacing, and the annotation-to-wall distance is the polyp's height.
    assert np.min(np.linalg.norm(ps.points(k) - torus.polyp_apex_mm, axis=1)) < 0.6
    assert result.polyps[0].wall_distance_mm == pytest.approx(torus.polyp_height_mm, abs=0.3)
    # Mean normal into the lumen: against the outward radial direction at the polyp.
    radial = (torus.polyp_base_mm - torus.centre_mm) / np.linalg.norm(torus.polyp_base_mm - torus.centre_mm)
    assert ps.normals[k] @ radial < -0.9


def test_count_evenness_and_density(oblique_run):
    _, _, result = oblique_run
    ps = result.patches
    assert len(ps) == SETTINGS.n_patches
    nn = cKDTree(ps.centers_mm).query(ps.centers_mm, k=2)[0][:, 1]
    cv = nn.std() / nn.mean()
    assert cv < 0.2, f"nearest-centre spacing CV {cv:.3f}"
    # Even density: points per patch vary little where patches are whole discs on the wall.
    n = ps.n_points
    assert n.min() > 0.5 * np.median(n)
    pts = ps.points(1).astype(float)
    gaps = cKDTree(pts).query(pts, k=2)[0][:, 1]
    assert gaps.min() >= SETTINGS.point_spacing_mm * 0.999
    assert gaps.std() / gaps.mean() < 0.25


def test_patches_are_geodesic_discs(oblique_run):
    torus, _, result = oblique_run
    ps = result.patches
    for i in range(1, len(ps), 7):
        d = np.linalg.norm(ps.points(i) - ps.centers_mm[i], axis=1)
        assert d.max() <= SETTINGS.patch_radius_mm + 1e-3   # geodesic >= Euclidean
        assert d.max() > 0.8 * SETTINGS.patch_radius_mm


def test_outputs_follow_the_formats(oblique_run):
    _, ct, result = oblique_run
    out = result.out_dir
    assert sorted(p.name for p in out.iterdir()) == [".colonmatch", "colon.ply", "ctc.json", "patches.csv",
                                                    "patches.npz", "preview.png"]
    report = json.loads((out / "ctc.json").read_text())
    assert report["settings"] == dataclasses.asdict(SETTINGS)
    assert report["lumen"]["volume_ml"] == pytest.approx(result.lumen_volume_ml)
    assert report["ct"]["direction"] == pytest.approx(ct.direction.ravel().tolist())
    lines = (out / "patches.csv").read_text().splitlines()
    assert lines[0] == "patch_id,cx,cy,cz,nx,ny,nz,n_points,label,polyp_id"
    assert len(lines) == SETTINGS.n_patches + 1
    loaded = load_patches(out)
    assert len(loaded) == len(result.patches)
    assert np.array_equal(loaded.offsets, result.patches.offsets)
    assert loaded.settings == SETTINGS
    # ctc.json loads back into its record: the same settings, lumen, mesh and polyps.
    record = load_ctc_record(out)
    assert record.settings == SETTINGS and record.polyps == result.polyps
    assert record.lumen.volume_ml == result.lumen_volume_ml and record.lumen.mask == "built-in"
    assert record.mesh.triangles == result.n_triangles and record.patches.count == len(result.patches)
    assert record.ct.shape_xyz == tuple(ct.shape_xyz)
    with np.load(out / "patches.npz") as z:
        assert z["centers_mm"].dtype == np.float64 and z["points_mm"].dtype == np.float32
        assert z["labels"].dtype == np.dtype("<U8") and z["polyp_ids"].dtype == np.int64
        assert z["radius_mm"].shape == () and z["settings_json"].shape == ()


def test_same_seed_same_bytes(oblique_run, tmp_path):
    torus, ct, result = oblique_run
    again = extract_ctc(ct, tmp_path / "again", settings=SETTINGS, annotations=_polyp(torus))
    a, b = result.patches, again.patches
    assert np.array_equal(a.points_mm, b.points_mm) and np.array_equal(a.centers_mm, b.centers_mm)
    assert (result.out_dir / "patches.csv").read_bytes() == (again.out_dir / "patches.csv").read_bytes()


def test_flipped_axis_and_dicom_series_keep_the_physical_frame(tmp_path):
    from colonmatch.io.ct import write_dicom_series

    torus = _torus(polyp_angle_rad=2.5)
    ct = make_volume(torus, spacing_xyz=(0.75, 0.6, 1.25), direction=FLIPPED, seed=3)
    write_dicom_series(tmp_path / "dicom", ct)
    result = extract_ctc(tmp_path / "dicom", tmp_path / "out", settings=SETTINGS, annotations=_polyp(torus))
    V, N = _mesh_vertices(result.out_dir)
    d = true_distance_mm(torus, V)
    assert np.median(d) < 0.1 and np.percentile(d, 95) < 0.3
    assert np.mean(torus.signed_distance(V + 0.3 * N) < torus.signed_distance(V)) > 0.99
    k = int(np.flatnonzero(result.patches.labels == "polyp")[0])
    assert np.min(np.linalg.norm(result.patches.points(k) - torus.polyp_apex_mm, axis=1)) < 0.6


def test_fold_labels_from_shape_and_from_annotations(tmp_path):
    fold_angle = -1.5
    torus = _torus(fold_angle_rad=fold_angle)
    ct = make_volume(torus, direction=OBLIQUE, seed=1)

    def ring_offset_mm(points):
        q = points - torus.centre_mm
        dphi = (np.arctan2(q[:, 1], q[:, 0]) - fold_angle + np.pi) % (2 * np.pi) - np.pi
        return np.abs(dphi) * torus.R_mm

    # From shape: patches on the crest are folds, patches far from it and from the polyp wall.
    dense = dataclasses.replace(SETTINGS, n_patches=300)   # some centres then fall on the crest
    shape = extract_ctc(ct, tmp_path / "shape", settings=dense, annotations=_polyp(torus)).patches
    off = ring_offset_mm(shape.centers_mm)
    far_polyp = np.linalg.norm(shape.centers_mm - torus.polyp_base_mm, axis=1) > 2 * torus.polyp_radius_mm
    crest = (off < 0.6) & far_polyp
    assert crest.any()
    assert np.all(shape.labels[crest] == "fold")
    assert np.all(shape.labels[(off > 4.0) & far_polyp] == "wall")
    # From annotations: the fold at its arc length along the ring's centreline.
    s_fold = (fold_angle % (2 * np.pi)) * torus.R_mm
    fold_point = torus.centre_mm + (torus.R_mm + torus.r_mm - torus.fold_height_mm) * np.array(
        [np.cos(fold_angle), np.sin(fold_angle), 0.0])
    ann = Annotations(_polyp(torus).polyps, (FoldAnnotation(0, s_fold, fold_point, torus.fold_height_mm),),
                      ring_centerline(torus))
    truth = extract_ctc(ct, tmp_path / "truth", settings=SETTINGS, annotations=ann).patches
    off = ring_offset_mm(truth.centers_mm)
    q = truth.centers_mm - torus.centre_mm
    outer_side = (q[:, :2] @ np.array([np.cos(fold_angle), np.sin(fold_angle)])) > torus.R_mm
    is_fold = truth.labels == "fold"
    assert is_fold.any()
    assert np.all(off[is_fold] <= SETTINGS.fold_match_mm + 0.5)
    assert np.all(truth.labels[(off < 2.0) & outer_side] == "fold")
    assert np.count_nonzero(truth.labels == "polyp") == 1


def test_seed_point_picks_the_component(tmp_path):
    torus = _torus()
    ct = make_volume(torus, direction=np.eye(3), bubble_radius_mm=9.0)
    in_bubble = torus.centre_mm + np.array([0.0, 0.0, 1.0])
    bubble = extract_ctc(ct, tmp_path / "bubble", settings=dataclasses.replace(SETTINGS, n_patches=20),
                         seed_point_mm=in_bubble)
    assert bubble.lumen_volume_ml == pytest.approx(4 / 3 * np.pi * 9.0 ** 3 / 1000.0, rel=0.05)
    V, _ = _mesh_vertices(bubble.out_dir)
    assert np.abs(np.linalg.norm(V - torus.centre_mm, axis=1) - 9.0).max() < 0.3
    in_colon = torus.centre_mm + np.array([torus.R_mm, 0.0, 0.0])
    colon = extract_ctc(ct, tmp_path / "colon", settings=dataclasses.replace(SETTINGS, n_patches=20),
                        seed_point_mm=in_colon)
    assert colon.lumen_volume_ml > 25.0


def test_decimation_and_smoothing_keep_accuracy_and_orientation(oblique_run, tmp_path):
    torus, ct, full = oblique_run
    small = extract_ctc(ct, tmp_path / "small", settings=dataclasses.replace(
        SETTINGS, target_triangles=5000, taubin_iterations=10), annotations=_polyp(torus))
    assert 4500 <= small.n_triangles <= 5000 < full.n_triangles
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(small.out_dir / "colon.ply"))
    # Measure over the area, not at the vertices (decimation crowds them where it curves).
    d = true_distance_mm(torus, area_samples(np.asarray(mesh.vertices), np.asarray(mesh.triangles), 30000))
    assert np.median(d) < 0.1 and np.percentile(d, 95) < 0.3
    V, N = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
    assert np.mean(torus.signed_distance(V + 0.3 * N) < torus.signed_distance(V)) > 0.99
    assert small.area_mm2 == pytest.approx(full.area_mm2, rel=0.01)

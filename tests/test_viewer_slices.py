"""CT slices for the viewer: orientation and scale on a tilted synthetic CT, window presets,
overlays on render's own pixel grid, and finding the run's CT by reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from colonmatch.io.ct import CTVolume, write_ct, write_dicom_series
from colonmatch.run.record import RunInputs, RunRecord, write_run_record
from colonmatch.run.settings import RunSettings
from colonmatch.viewer.slices import (
    PLANES,
    WINDOWS,
    CTSlices,
    Window,
    find_ct,
    overlay,
    plane_points,
    project,
    read_result_ct,
    resolve_window,
)
from tests.fixtures.synthetic.result_dir import make_result_dir

SIZE_MM, PX = 80.0, 256
PITCH = SIZE_MM / PX                    # 0.3125 mm: 10 mm is 32 pixels
MID = PX // 2


def _rotation(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    t = np.deg2rad(deg)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


# A tilted, flipped (RAS-stored: x and y reversed), anisotropic grid with an offset origin:
# every step from voxel to physical mm is exercised.
DIRECTION = _rotation([0.3, -0.2, 1.0], 25.0) @ np.diag([-1.0, -1.0, 1.0])
SPACING = np.array([0.7, 0.8, 1.25])
ORIGIN = np.array([-40.0, 35.0, 120.0])


def _ct(shape_zyx=(48, 80, 80), fill=-1000.0) -> CTVolume:
    return CTVolume(np.full(shape_zyx, fill, np.float32), SPACING.copy(), ORIGIN.copy(),
                    DIRECTION.copy())


def _bright_voxel_ct(ijk=(40, 37, 22), hu=1000.0):
    ct = _ct()
    ct.hu_zyx[ijk[2], ijk[1], ijk[0]] = hu
    return ct, ct.index_to_physical(np.array([ijk]))[0]


# ----- orientation and scale -----

def test_planes_are_radiological_and_right_handed_in_lps():
    ax, co, sa = PLANES["axial"], PLANES["coronal"], PLANES["sagittal"]
    # Axial: patient's left (+x) to the image right, so the patient's right is on the left;
    # posterior (+y) down, so anterior is up.
    assert ax.u == (1, 0, 0) and ax.v == (0, 1, 0)
    assert co.u == (1, 0, 0) and co.v == (0, 0, -1)         # superior up
    assert sa.u == (0, 1, 0) and sa.v == (0, 0, -1)         # anterior on the left
    for p in PLANES.values():
        assert abs(np.dot(p.u, p.normal)) == abs(np.dot(p.v, p.normal)) == 0


@pytest.mark.parametrize("offset_mm, expect", [
    # The voxel 10 mm from the centre in each LPS direction: where each plane shows it
    # (None: off that plane, not shown).
    ((10, 0, 0), {"axial": (MID, MID + 32), "coronal": (MID, MID + 32), "sagittal": None}),
    ((-10, 0, 0), {"axial": (MID, MID - 32), "coronal": (MID, MID - 32), "sagittal": None}),
    ((0, 10, 0), {"axial": (MID + 32, MID), "coronal": None, "sagittal": (MID, MID + 32)}),
    ((0, 0, 10), {"axial": None, "coronal": (MID - 32, MID), "sagittal": (MID - 32, MID)}),
    ((0, 0, 0), {"axial": (MID, MID), "coronal": (MID, MID), "sagittal": (MID, MID)}),
])
def test_bright_voxel_shows_where_the_orientation_puts_it(offset_mm, expect):
    ct, p = _bright_voxel_ct()
    hu = CTSlices(ct).sample_hu(p - np.asarray(offset_mm, float), size_mm=SIZE_MM, px=PX)
    for name, pixel in expect.items():
        img = hu[name]
        if pixel is None:
            assert img.max() < -990, name
            continue
        assert np.unravel_index(np.argmax(img), img.shape) == pixel, name
        # Sampled at the voxel centre itself: trilinear gives the voxel's own value.
        assert img[pixel] == pytest.approx(1000.0, abs=1e-2), name


def test_sphere_keeps_its_size_and_place_on_a_tilted_anisotropic_grid():
    ct = _ct()
    centre = ct.index_to_physical(np.array([[40.0, 38.0, 24.0]]))[0]
    k, j, i = np.indices(ct.hu_zyx.shape)
    xyz = ct.index_to_physical(np.column_stack([i.ravel(), j.ravel(), k.ravel()]))
    inside = (np.linalg.norm(xyz - centre, axis=1) <= 8.0).reshape(ct.hu_zyx.shape)
    ct.hu_zyx[inside] = 40.0
    images = CTSlices(ct).render(centre, window="ctc", size_mm=SIZE_MM, px=PX)
    assert all(img.shape == (PX, PX, 3) and img.dtype == np.uint8 for img in images.values())
    for name, hu in CTSlices(ct).sample_hu(centre, size_mm=SIZE_MM, px=PX).items():
        disc = hu > (40.0 - 1000.0) / 2              # half-way between wall and air
        r_mm = np.sqrt(disc.sum() / np.pi) * PITCH
        assert r_mm == pytest.approx(8.0, abs=0.3), name
        rows, cols = np.nonzero(disc)
        assert abs(rows.mean() - MID) < 1.5 and abs(cols.mean() - MID) < 1.5, name


def test_slices_match_simpleitk_linear_resampling():
    import SimpleITK as sitk

    ct = _ct()
    ct.hu_zyx[:] = np.random.default_rng(3).normal(0, 500, ct.hu_zyx.shape)
    image = sitk.GetImageFromArray(ct.hu_zyx)
    image.SetSpacing(tuple(ct.spacing_xyz))
    image.SetOrigin(tuple(ct.origin_xyz))
    image.SetDirection(tuple(ct.direction.ravel()))
    c = ct.index_to_physical(np.array([[40.3, 38.7, 23.2]]))[0]
    px, size = 64, 20.0
    ours = CTSlices(ct).sample_hu(c, size_mm=size, px=px)
    for name, p in PLANES.items():
        u, v, n = (np.asarray(a, float) for a in (p.u, p.v, p.normal))
        ref = sitk.Resample(
            image, [px, px, 1], sitk.Transform(), sitk.sitkLinear,
            tuple(c - (px // 2) * (size / px) * (u + v)), (size / px,) * 3,
            tuple(np.column_stack([u, v, n]).ravel()), -1024.0, sitk.sitkFloat32)
        np.testing.assert_allclose(ours[name], sitk.GetArrayFromImage(ref)[0], atol=2e-3,
                                   err_msg=name)


def test_plane_points_and_project_are_inverse_and_centre_on_the_middle_pixel():
    c = np.array([3.0, -4.0, 7.5])
    for name in PLANES:
        grid = plane_points(name, c, size_mm=SIZE_MM, px=PX)
        np.testing.assert_allclose(grid[MID, MID], c)
        r, col, off = project(grid.reshape(-1, 3), name, c, size_mm=SIZE_MM, px=PX)
        rr, cc = np.indices((PX, PX))
        np.testing.assert_allclose(r, rr.ravel(), atol=1e-9)
        np.testing.assert_allclose(col, cc.ravel(), atol=1e-9)
        np.testing.assert_allclose(off, 0, atol=1e-9)


def test_outside_the_volume_is_air():
    ct, p = _bright_voxel_ct()
    hu = CTSlices(ct).sample_hu(p + [500.0, 0, 0], size_mm=SIZE_MM, px=32)
    assert all(np.all(h == -1024.0) for h in hu.values())


# ----- windows -----

def test_window_presets_map_hu_as_stated():
    ctc = WINDOWS["ctc"]
    assert (ctc.width_hu, ctc.level_hu) == (1500.0, -200.0) and ctc.source
    g = ctc.grey(np.array([-2000.0, -950.0, -200.0, 550.0, 3000.0]))
    np.testing.assert_array_equal(g, [0, 0, 128, 255, 255])
    assert WINDOWS["soft-tissue"].grey(np.array([40.0 - 200, 40.0, 40.0 + 200])).tolist() == [0, 128, 255]
    assert WINDOWS["lung"].grey(np.array([-500.0])).tolist() == [128]
    assert WINDOWS["bone"].grey(np.array([-750.0, 1750.0])).tolist() == [0, 255]
    custom = resolve_window((100, 0))
    assert custom.grey(np.array([-50.0, -25.0, 0.0, 50.0])).tolist() == [0, 64, 128, 255]
    assert resolve_window("bone") is WINDOWS["bone"]
    with pytest.raises(ValueError, match="ctc, lung, soft-tissue, bone"):
        resolve_window("abdomen")
    with pytest.raises(ValueError, match="width"):
        Window(0.0, 40.0)


def test_render_applies_the_chosen_window():
    ct = _ct(fill=40.0)
    c = ct.index_to_physical(np.array([[40.0, 40.0, 24.0]]))[0]
    s = CTSlices(ct)
    assert s.render(c, window="soft-tissue", px=16)["axial"][8, 8].tolist() == [128] * 3
    # 40 HU in the CTC window: (40 + 950) / 1500 of the way to white.
    assert s.render(c, window="ctc", px=16)["axial"][8, 8, 0] == round(990 / 1500 * 255)


# ----- overlays -----

def test_overlay_points_land_on_the_pixels_render_shows_them():
    ct, p = _bright_voxel_ct()
    s = CTSlices(ct)
    for name, plane in PLANES.items():
        # Centre the plane 10 mm and -7.5 mm away from the voxel along its column and row axes.
        c = p - 10.0 * np.asarray(plane.u) + 7.5 * np.asarray(plane.v)
        img = {name: s.render(c, size_mm=SIZE_MM, px=PX)[name]}
        shown = np.unravel_index(np.argmax(img[name][..., 0]), (PX, PX))
        assert shown == (MID - 24, MID + 32), name
        drawn = overlay(img, c, points_mm=p[None], size_mm=SIZE_MM, dot_px=0, crosshair=False,
                        scale_bar=False, points_rgb=(1, 2, 3))[name]
        changed = np.argwhere(np.any(drawn != img[name], axis=2))
        assert changed.tolist() == [list(shown)], name
        assert drawn[shown].tolist() == [1, 2, 3]


def test_overlay_slab_outline_crosshair_and_scale_bar():
    blank = {n: np.zeros((PX, PX, 3), np.uint8) for n in PLANES}
    c = np.array([10.0, 20.0, 30.0])
    pts = c + np.array([[0, 0, 0], [10, 0, 1.0], [0, 0, 2.0]])      # centre; 10 mm left, 1 mm up; 2 mm up
    out = overlay(blank, c, points_mm=pts, outline_mm=c + np.array([[0, 10.0, 0]]),
                  size_mm=SIZE_MM, slab_mm=1.5, dot_px=0, crosshair=False, scale_bar=False)
    ax, co, sa = out["axial"], out["coronal"], out["sagittal"]
    mag, amber = [255, 64, 200], [255, 210, 0]
    # Axial (z = 30): the centre and the point 1 mm above are within the slab, 2 mm is not.
    assert ax[MID, MID].tolist() == mag and ax[MID, MID + 32].tolist() == mag
    assert np.count_nonzero(ax.any(2)) == 3 and ax[MID + 32, MID].tolist() == amber
    # Coronal (y = 20): the point 2 mm up shows, 6.4 px above the centre; the outline point
    # 10 mm posterior does not.
    assert co[MID - 6, MID].tolist() == mag and co[MID - 3, MID + 32].tolist() == mag
    assert np.count_nonzero(co.any(2)) == 3
    # Sagittal (x = 10): the outline point 10 mm posterior lies right of the centre.
    assert sa[MID, MID + 32].tolist() == amber and sa[MID, MID].tolist() == mag

    marks = overlay(blank, c, size_mm=SIZE_MM)["axial"]
    assert marks[MID, MID].tolist() == [0, 0, 0]                # the centre is left visible
    assert marks[MID, MID + 5].any() and marks[MID - 5, MID].any()
    bar = np.nonzero(marks[PX - 9, :, :].any(1))[0]             # 10 mm = 32 px, from column 8
    assert bar.min() == 8 and bar.max() == 8 + 32


def test_overlay_hull_and_colours_per_point():
    blank = {"axial": np.zeros((PX, PX, 3), np.uint8)}
    c = np.zeros(3)
    square = np.array([[-5, -5, 4.0], [5, -5, -4.0], [5, 5, 4.0], [-5, 5, -4.0], [0, 0, 9.0]])
    out = overlay(blank, c, outline_mm=square, size_mm=SIZE_MM, hull=True, dot_px=0,
                  crosshair=False, scale_bar=False)["axial"]
    # The footprint's edges, 16 px from the centre; its corners are all off the slab.
    assert out[MID - 16, MID].any() and out[MID, MID + 16].any() and not out[MID, MID].any()
    colors = np.array([[9, 9, 9], [200, 0, 0]], np.uint8)
    out = overlay(blank, c, points_mm=np.array([[0, 0, 0], [2.5, 0, 0]]), point_colors=colors,
                  size_mm=SIZE_MM, dot_px=0, crosshair=False, scale_bar=False)["axial"]
    assert out[MID, MID].tolist() == [9, 9, 9] and out[MID, MID + 8].tolist() == [200, 0, 0]


# ----- finding the run's CT -----

def _small_ct(fill=-1000.0) -> CTVolume:
    return CTVolume(np.full((6, 12, 10), fill, np.float32), np.array([1.0, 1.0, 2.0]),
                    np.array([-5.0, 3.0, 7.0]), np.eye(3))


def _ctc_json(result: Path, ct: CTVolume, source: str = "ct.nii.gz") -> None:
    """ctc/ctc.json as the CTC stage writes it, naming ``source`` and ``ct``'s grid."""
    from colonmatch.ctc import CTCSettings
    from colonmatch.ctc.record import (
        CTCRecord,
        CTGrid,
        LumenRecord,
        MeshRecord,
        PatchCounts,
        write_ctc_record,
    )

    grid = CTGrid(shape_xyz=tuple(ct.shape_xyz), spacing_xyz=tuple(ct.spacing_xyz.tolist()),
                  origin_xyz=tuple(ct.origin_xyz.tolist()),
                  direction=tuple(ct.direction.ravel().tolist()))
    write_ctc_record(result / "ctc", CTCRecord(
        source=source, settings=CTCSettings(), ct=grid,
        lumen=LumenRecord(volume_ml=1.0, air_hu=-1000.0, wall_hu=0.0),
        mesh=MeshRecord(triangles_marching_cubes=2, triangles=2, vertices=4, area_mm2=1.0),
        patches=PatchCounts(count=8, radius_mm=10.0, labels={"wall": 8}, points_min=1,
                            points_median=1.0, points_max=1)))


def _run_json(result: Path, ct: str | None = "ct.nii.gz", series=None, case="../case") -> None:
    write_run_record(result, RunRecord(case=case, inputs=RunInputs(ct=ct, frames="frames"),
                                       metric=True, settings=RunSettings(series=series),
                                       timings_s={}))


@pytest.fixture()
def run(tmp_path):
    """A synthetic result (it writes no run.json: the test writes one) beside its case (the
    viewer reads a recorded case only when it is a case folder: a CT, frames, intrinsics)."""
    result = make_result_dir(tmp_path / "result", n_patches=8, n_theta=16, n_len=10,
                             n_frames=2, frames=False).root
    (tmp_path / "case" / "frames").mkdir(parents=True)
    (tmp_path / "case" / "intrinsics.json").write_text("{}")
    ct = _small_ct(-321.0)
    write_ct(tmp_path / "case" / "ct.nii.gz", ct)
    _ctc_json(result, ct)
    return result, ct


def test_find_ct_from_run_json_reads_by_reference(run, tmp_path):
    result, ct = run
    assert not (result / "run.json").exists()           # make_result_dir writes none
    _run_json(result)
    before = sorted(p.relative_to(result) for p in result.rglob("*"))
    assert find_ct(result) == ((tmp_path / "case" / "ct.nii.gz").resolve(), None)
    assert find_ct(result / "score")[0].name == "ct.nii.gz"            # the score folder too
    notes: list[str] = []
    got = read_result_ct(result, notes=notes)
    assert notes == [] and got.hu_zyx.shape == ct.hu_zyx.shape
    np.testing.assert_array_equal(got.hu_zyx, -321.0)
    np.testing.assert_allclose(got.origin_xyz, ct.origin_xyz)
    assert sorted(p.relative_to(result) for p in result.rglob("*")) == before   # nothing written


def test_missing_ct_is_none_with_a_reason_not_an_error(run, tmp_path):
    result, _ = run
    _run_json(result)
    (tmp_path / "case" / "ct.nii.gz").unlink()
    notes: list[str] = []
    assert find_ct(result, notes=notes) is None
    assert read_result_ct(result) is None
    assert len(notes) == 1 and "ct.nii.gz" in notes[0] and "not where run.json names it" in notes[0]
    assert str(tmp_path) not in notes[0]                # no absolute input path in a note
    _run_json(result, ct=None)
    notes.clear()
    assert find_ct(result, notes=notes) is None and "names no CT" in notes[0]


def test_find_ct_from_ctc_json_without_run_json(run, tmp_path):
    result, ct = run
    notes: list[str] = []
    assert find_ct(result, notes=notes) is None and "no run.json" in notes[0]
    write_ct(result / "ct.nii.gz", ct)                  # a CTC made in the result folder itself
    assert find_ct(result) == ((result / "ct.nii.gz").resolve(), None)


def test_ct_outside_the_case_and_result_folders_is_not_read(run, tmp_path):
    result, ct = run
    (tmp_path / "elsewhere").mkdir()
    write_ct(tmp_path / "elsewhere" / "ct.nii.gz", ct)
    (tmp_path / "case" / "ct.nii.gz").unlink()
    _run_json(result, ct="../elsewhere/ct.nii.gz")
    notes: list[str] = []
    assert find_ct(result, notes=notes) is None
    assert "outside the result and case folders" in notes[0]


def test_ct_on_another_grid_than_the_colon_is_refused(run, tmp_path):
    result, _ = run
    _run_json(result)
    moved = _small_ct()
    _ctc_json(result, CTVolume(moved.hu_zyx, moved.spacing_xyz, moved.origin_xyz + 30, moved.direction))
    notes: list[str] = []
    assert read_result_ct(result, notes=notes) is None
    assert "not the CT the colon was meshed from (another origin)" in notes[0]


def test_dicom_folder_with_two_series_reads_the_recorded_one(run, tmp_path):
    result, _ = run
    dicom = tmp_path / "case" / "ct_dicom"
    dicom.mkdir()
    for seed, fill in ((1, -100.0), (2, 200.0)):       # both series in one folder
        write_dicom_series(tmp_path / f"s{seed}", _small_ct(fill), series_uid_seed=seed,
                           series_number=seed)
        for f in (tmp_path / f"s{seed}").iterdir():
            f.rename(dicom / f"s{seed}_{f.name}")
    _ctc_json(result, _small_ct(), source="ct_dicom")
    _run_json(result, ct="ct_dicom", series="2")        # SeriesNumber 2
    assert find_ct(result) == (dicom.resolve(), "2")
    got = read_result_ct(result)
    np.testing.assert_array_equal(got.hu_zyx, 200.0)
    _run_json(result, ct="ct_dicom", series=None)       # ambiguous: a note, not an exception
    notes: list[str] = []
    assert read_result_ct(result, notes=notes) is None
    assert "2 DICOM series" in notes[0] and str(tmp_path) not in notes[0]
    _run_json(result, ct="ct_dicom", series="7")        # names no series
    notes.clear()
    assert read_result_ct(result, notes=notes) is None
    assert "names no series of ct_dicom" in notes[0] and str(tmp_path) not in notes[0]

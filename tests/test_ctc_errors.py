"""Bad input to the CTC stage: one clear error naming the input and the problem, nothing written."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from colonmatch.ctc import CTCSettings, extract_ctc, load_patches, read_annotations
from colonmatch.errors import InputError
from colonmatch.io.atomic import MARKER
from colonmatch.io.ct import CTVolume, write_ct
from tests.fixtures.synthetic.torus_ct import Torus, make_volume

SETTINGS = CTCSettings(n_patches=20, patch_radius_mm=6.0, point_spacing_mm=0.8)


@pytest.fixture(scope="module")
def torus_ct():
    torus = Torus(centre_mm=np.array([0.0, 0.0, 0.0]))
    return torus, make_volume(torus)


def _volume(hu_zyx, spacing=(1.0, 1.0, 1.0)) -> CTVolume:
    return CTVolume(hu_zyx=np.asarray(hu_zyx, np.float32), spacing_xyz=np.array(spacing, float),
                    origin_xyz=np.zeros(3), direction=np.eye(3))


def _fails(tmp_path, ct, match, **kw) -> InputError:
    out = tmp_path / "out"
    with pytest.raises(InputError, match=match) as info:
        extract_ctc(ct, out, settings=kw.pop("settings", SETTINGS), **kw)
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]   # no temporary left
    return info.value


def test_photo_values_are_not_a_ct(tmp_path):
    img = tmp_path / "photo.mha"
    rng = np.random.default_rng(0)
    write_ct(img, _volume(rng.integers(0, 256, (20, 30, 30))))
    err = _fails(tmp_path, img, "not a plausible Hounsfield range")
    assert err.source == str(img)


def test_constant_image_is_not_a_ct(tmp_path):
    _fails(tmp_path, _volume(np.full((10, 12, 12), -1000.0)), "nearly constant")


def test_no_air_lumen(tmp_path, torus_ct):
    _, ct = torus_ct
    solid = np.where(ct.hu_zyx < -800, 40.0, ct.hu_zyx)   # colon and bubble filled with tissue
    solid[:, :, :3] = -1000.0                             # but air outside the body remains
    _fails(tmp_path, dataclasses.replace(ct, hu_zyx=solid.astype(np.float32)), "no air lumen")


def test_no_air_at_all(tmp_path):
    hu = np.random.default_rng(1).normal(0.0, 300.0, (20, 20, 20)).clip(-700, None)
    hu[0, 0, 0] = -750.0
    _fails(tmp_path, _volume(hu), "no air lumen")


def test_tiny_gas_bubble_is_not_a_colon(tmp_path):
    hu = np.full((20, 20, 20), 40.0)
    hu[0] = -1000.0
    hu[9:11, 9:11, 9:11] = -1000.0
    _fails(tmp_path, _volume(hu), "no air lumen")


def test_2d_and_empty_images(tmp_path):
    import SimpleITK as sitk

    flat = tmp_path / "slice.mha"
    sitk.WriteImage(sitk.GetImageFromArray(np.zeros((16, 16), np.int16)), str(flat))
    _fails(tmp_path, flat, "3D")
    thin = tmp_path / "thin.nii.gz"
    write_ct(thin, _volume(np.zeros((1, 16, 16))))
    _fails(tmp_path, thin, "empty or 2D")
    _fails(tmp_path, _volume(np.zeros((16, 16, 1)) - 1000.0), "empty or 2D")


def test_missing_and_wrong_files(tmp_path):
    _fails(tmp_path, tmp_path / "nope.nii.gz", "CT not found")
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    _fails(tmp_path, text, "not a CT file")
    broken = tmp_path / "broken.nii.gz"
    broken.write_bytes(b"\x1f\x8b garbage")
    _fails(tmp_path, broken, "cannot read CT")
    (tmp_path / "empty_dir").mkdir()
    _fails(tmp_path, tmp_path / "empty_dir", "no DICOM series")


def test_seed_point_outside_volume_or_in_tissue(tmp_path, torus_ct):
    torus, ct = torus_ct
    err = _fails(tmp_path, ct, "outside the CT volume", seed_point_mm=[500.0, 0.0, 0.0])
    assert err.source == "--seed-point"
    in_wall = torus.centre_mm + np.array([torus.R_mm + torus.r_mm + 3.0, 0.0, 0.0])
    _fails(tmp_path, ct, "not in air", seed_point_mm=in_wall)


def test_annotation_off_the_wall_names_the_file(tmp_path, torus_ct):
    _, ct = torus_ct
    csv = tmp_path / "report.csv"
    csv.write_text("polyp_id,x,y,z,diameter_mm\n1,-24.0,0.0,80.0,6\n")
    err = _fails(tmp_path, ct, "from the colon wall", annotations=csv)
    assert err.source == str(csv)


def test_bad_annotation_files(tmp_path):
    cases = {
        "header.csv": ("id,x,y,z\n1,0,0,0\n", "header"),
        "numbers.csv": ("polyp_id,x,y,z,diameter_mm\n1,a,0,0,6\n", "line 2"),
        "empty.csv": ("polyp_id,x,y,z,diameter_mm\n", "no polyp rows"),
        "dupes.csv": ("polyp_id,x,y,z,diameter_mm\n1,0,0,0,6\n1,1,1,1,6\n", "repeat"),
        "truth.json": ('{"polyps": [{"id": 0}]}', "base_center"),
        "bad.json": ("{not json", "not valid JSON"),
        "nopolyps.json": ('{"folds": []}', "polyps"),
        "report.txt": ("1,2,3", ".csv"),
    }
    for name, (text, match) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(InputError, match=match) as info:
            read_annotations(path)
        assert info.value.source == str(path)
    with pytest.raises(InputError, match="not found"):
        read_annotations(tmp_path / "missing.csv")


def test_good_annotation_files(tmp_path):
    csv = tmp_path / "report.csv"
    csv.write_text("polyp_id,x,y,z,diameter_mm\n3,1.5,-2,10,8\n5, 4, 5, 6, 15\n")
    ann = read_annotations(csv)
    assert [p.polyp_id for p in ann.polyps] == [3, 5]
    assert np.allclose(ann.polyps[1].center_mm, [4, 5, 6]) and ann.polyps[1].diameter_mm == 15
    truth = tmp_path / "truth.json"
    truth.write_text('{"polyps": [{"id": 0, "diameter_mm": 8, "base_center": [1, 2, 3]}], '
                     '"folds": [{"id": 4, "s_mm": 20.5, "center": [0, 1, 0], "height_mm": 5}], '
                     '"centerline_mm": [[0, 0, 0], [0, 0, 1], [0, 0, 2]]}')
    ann = read_annotations(truth)
    assert ann.polyps[0].polyp_id == 0 and ann.folds[0].s_mm == 20.5
    assert ann.centerline_mm.shape == (3, 3)


@pytest.mark.parametrize("change, option, match", [
    ({"air_threshold_hu": -400.0}, "--air-threshold", "must lie below"),
    ({"n_patches": 0}, "--patches", "at least one"),
    ({"patch_radius_mm": -1.0}, "--patch-radius", "> 0 mm"),
    ({"point_spacing_mm": 6.0}, "point_spacing_mm", "patch radius"),
    ({"seed": -1}, "seed", ">= 0"),
    ({"target_triangles": 10}, "settings", "target_triangles"),
    ({"fold_match_mm": float("nan")}, "fold_match_mm", "finite"),
])
def test_bad_settings_fail_when_made(change, option, match):
    """Settings no run can use are refused when they are made, naming the option."""
    with pytest.raises(InputError, match=match) as info:
        dataclasses.replace(SETTINGS, **change)
    assert info.value.source == option


def test_settings_too_many_patches_for_the_wall(tmp_path, torus_ct):
    _, ct = torus_ct
    _fails(tmp_path, ct, "too small", settings=dataclasses.replace(SETTINGS, n_patches=10**6))


def test_existing_output_needs_overwrite(tmp_path, torus_ct):
    _, ct = torus_ct
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    for overwrite in (False, True):     # not colonmatch's: refused even with overwrite
        with pytest.raises(InputError, match="not a colonmatch output"):
            extract_ctc(ct, out, settings=SETTINGS, overwrite=overwrite)
    assert (out / "keep.txt").read_text() == "mine"
    (out / MARKER).write_text("colonmatch ctc\n")    # as an earlier `colonmatch ctc` left it
    with pytest.raises(InputError, match="--overwrite"):
        extract_ctc(ct, out, settings=SETTINGS)
    extract_ctc(ct, out, settings=SETTINGS, overwrite=True)
    assert not (out / "keep.txt").exists() and (out / "patches.npz").is_file()


def test_load_patches_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_patches(tmp_path / "missing")
    with pytest.raises(InputError, match="no patches.npz"):
        load_patches(tmp_path)
    (tmp_path / "patches.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(InputError, match="unreadable"):
        load_patches(tmp_path)
    np.savez(tmp_path / "patches.npz", centers_mm=np.zeros((2, 3)))
    with pytest.raises(InputError, match="missing"):
        load_patches(tmp_path)


def test_scanner_padding_and_ct_file_are_accepted(tmp_path, torus_ct):
    from colonmatch.ctc.segment import check_hu

    _, ct = torus_ct
    hu = ct.hu_zyx.copy()
    hu[:, :2, :2] = -3024.0          # outside the scan circle, as scanners store it
    assert check_hu(dataclasses.replace(ct, hu_zyx=hu), "ct")[0] == -3024.0
    write_ct(tmp_path / "ct.nii.gz", dataclasses.replace(ct, hu_zyx=hu))
    result = extract_ctc(tmp_path / "ct.nii.gz", tmp_path / "out", settings=SETTINGS)
    assert len(result.patches) == SETTINGS.n_patches

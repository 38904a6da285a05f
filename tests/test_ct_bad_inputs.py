"""Bad CT inputs of the CTC stage, as a careless user or a hostile file gives them: each ends in one
InputError naming the input and the problem (one `error:` line, exit 2, nothing written), and
the legitimate inputs beside them still read."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from colonmatch.ctc import CTCSettings, extract_ctc
from colonmatch.errors import InputError
from colonmatch.io.ct import (
    CTVolume,
    mask_from_labels,
    read_ct,
    read_mask,
    write_ct,
    write_dicom_series,
)
from colonmatch.io.dicom import list_series
from tests.fixtures.synthetic.torus_ct import Torus, make_volume

SETTINGS = CTCSettings(n_patches=20, patch_radius_mm=6.0, point_spacing_mm=0.8)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ct() -> CTVolume:
    return make_volume(Torus(centre_mm=np.zeros(3)))


@pytest.fixture(scope="module")
def dicom(ct, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("dicom") / "series"
    write_dicom_series(folder, ct)
    return folder


def _image(ct: CTVolume, values: np.ndarray, dtype):
    import SimpleITK as sitk

    image = sitk.GetImageFromArray(np.asarray(values).astype(dtype))
    image.SetSpacing(tuple(float(v) for v in ct.spacing_xyz))
    image.SetOrigin(tuple(float(v) for v in ct.origin_xyz))
    image.SetDirection(tuple(float(v) for v in ct.direction.ravel()))
    return image


def _write(path: Path, ct: CTVolume, values, dtype) -> Path:
    import SimpleITK as sitk

    sitk.WriteImage(_image(ct, values, dtype), str(path), useCompression=path.name.endswith(".gz"))
    return path


def _copy(folder: Path, tmp_path: Path) -> Path:
    out = tmp_path / folder.name
    shutil.copytree(folder, out)
    return out


def _cli(tmp_path: Path, *args: str) -> str:
    """``colonmatch ctc ARGS`` in ``tmp_path``: exit 2, one error line, nothing left behind."""
    before = set(os.listdir(tmp_path))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    res = subprocess.run([sys.executable, "-m", "colonmatch", "ctc", *args], cwd=tmp_path, env=env,
                         capture_output=True, timeout=60)
    err = res.stderr.decode("utf-8", "replace")
    assert res.returncode == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("error: ")
    assert set(os.listdir(tmp_path)) == before, "output or temporary folder left behind"
    return err


# -- lumen masks: only a label image --------------------------------------------------------

def _air(ct: CTVolume) -> np.ndarray:
    return ct.hu_zyx < -500


def test_a_probability_map_as_mask_is_refused(ct, tmp_path):
    prob = _write(tmp_path / "prob.nii.gz", ct, 0.1 + 0.8 * _air(ct), np.float32)
    with pytest.raises(InputError, match="fractional values.*probability map") as info:
        read_mask(prob, ct)
    assert info.value.source == str(prob)


def test_the_ct_itself_as_mask_is_refused(ct, tmp_path):
    path = tmp_path / "ct.nii.gz"
    write_ct(path, ct)
    with pytest.raises(InputError, match="look like Hounsfield units"):
        read_mask(path, ct)
    with pytest.raises(InputError, match="look like Hounsfield units"):   # a label does not help
        read_mask(path, ct, label=1)


def test_an_unsigned_ct_as_mask_is_an_intensity_image(ct, tmp_path):
    raw = _write(tmp_path / "raw.nii.gz", ct, (ct.hu_zyx + 1024).clip(0) * 3, np.uint16)
    with pytest.raises(InputError, match="distinct values.*intensity image"):
        read_mask(raw, ct, label=1)
    big = _write(tmp_path / "big.nii.gz", ct, _air(ct) * 70000, np.uint32)
    with pytest.raises(InputError, match="up to 70000, far beyond a label's"):
        read_mask(big, ct)


def test_several_labels_need_lumen_label_and_are_listed_with_their_counts(ct, tmp_path):
    labels = np.where(_air(ct), 1, 0) + (np.indices(ct.hu_zyx.shape)[2] % 6) * ~_air(ct)
    path = _write(tmp_path / "labels.nii.gz", ct, labels, np.uint8)
    with pytest.raises(InputError, match="holds 5 labels") as info:
        read_mask(path, ct)
    for k in range(1, 6):
        assert f"{k} ({np.count_nonzero(labels == k)} voxels)" in info.value.problem
    assert "--lumen-label" in info.value.problem
    np.testing.assert_array_equal(read_mask(path, ct, label=1), labels == 1)
    with pytest.raises(InputError, match="no voxel has label 9.*1 \\("):
        read_mask(path, ct, label=9)


def test_a_background_or_negative_lumen_label_is_refused(ct, tmp_path):
    for label in (0, -1):
        with pytest.raises(InputError, match="0 is the background") as info:
            extract_ctc(ct, tmp_path / "out", settings=SETTINGS, lumen_mask=_air(ct), lumen_label=label,
                        progress=False)
        assert info.value.source == "--lumen-label"
    assert not (tmp_path / "out").exists()


def test_a_mask_with_nan_is_refused(ct, tmp_path):
    values = _air(ct).astype(np.float32)
    values[3, 4, 5] = np.nan
    path = _write(tmp_path / "nan_mask.nii.gz", ct, values, np.float32)
    with pytest.raises(InputError, match="NaN"):
        read_mask(path, ct)


@pytest.mark.parametrize("values", [
    lambda air: air,                                   # bool
    lambda air: air.astype(np.uint8),                  # 0/1
    lambda air: air.astype(np.uint8) * 255,            # 0/255
    lambda air: air.astype(np.float32),                # 0.0/1.0, as a float NIfTI
    lambda air: air.astype(np.int32) * 7,              # one label of any value
])
def test_legitimate_masks_are_taken(ct, values):
    air = _air(ct)
    np.testing.assert_array_equal(mask_from_labels(values(air)), air)


def test_a_multi_label_array_needs_a_label_too(ct, tmp_path):
    labels = np.where(_air(ct), 2, 1).astype(np.int16)
    with pytest.raises(InputError, match="holds 2 labels"):
        extract_ctc(ct, tmp_path / "out", settings=SETTINGS, lumen_mask=labels, progress=False)
    assert not (tmp_path / "out").exists()


def test_a_mask_on_another_grid_is_refused(ct, tmp_path):
    moved = dataclasses.replace(ct, origin_xyz=ct.origin_xyz + 5.0)
    path = _write(tmp_path / "moved.nii.gz", moved, _air(ct), np.uint8)
    with pytest.raises(InputError, match="not on the CT's grid: origin"):
        read_mask(path, ct)


# -- DICOM series: every file read, one size ---------------------------------------------------

@pytest.mark.parametrize("cut", ["last_slice_short", "cut_to_1000_bytes"])
def test_a_truncated_slice_names_its_file(dicom, tmp_path, cut):
    folder = _copy(dicom, tmp_path)
    last = sorted(folder.iterdir())[-1]
    os.truncate(last, last.stat().st_size - 1 if cut == "last_slice_short" else 1000)
    with pytest.raises(InputError, match="truncated or damaged.*ends inside") as info:
        read_ct(folder)
    assert info.value.source == str(last)


def test_a_whole_dicom_file_of_no_series_is_no_error(ct, dicom, tmp_path):
    """A dose report (no pixel data) beside the slices: GDCM reads it into no series, and it is
    not cut short, so the CT reads as before."""
    import struct

    def element(group, number, vr, value: bytes) -> bytes:
        value += b"\0" * (len(value) % 2)
        if vr == b"OB":
            return struct.pack("<HH2sHI", group, number, vr, 0, len(value)) + value
        return struct.pack("<HH2sH", group, number, vr, len(value)) + value

    sop = b"1.2.840.10008.5.1.4.1.1.88.67"            # X-Ray Radiation Dose SR
    meta = (element(2, 1, b"OB", b"\0\1") + element(2, 2, b"UI", sop) + element(2, 3, b"UI", b"1.2.3.4")
            + element(2, 0x10, b"UI", b"1.2.840.10008.1.2.1"))
    body = (element(8, 0x16, b"UI", sop) + element(8, 0x60, b"CS", b"SR")
            + element(0x20, 0x0E, b"UI", b"1.2.3.4.9"))
    folder = _copy(dicom, tmp_path)
    report = b"\0" * 128 + b"DICM" + element(2, 0, b"UL", struct.pack("<I", len(meta))) + meta + body
    (folder / "dose_report.dcm").write_bytes(report)
    assert read_ct(folder).shape_xyz == ct.shape_xyz
    (folder / "dose_report.dcm").write_bytes(report[:-3])
    with pytest.raises(InputError, match="dose_report.dcm: a DICOM file .* truncated"):
        read_ct(folder)


def test_a_slice_copied_under_another_name_is_named(dicom, tmp_path):
    folder = _copy(dicom, tmp_path)
    shutil.copy(folder / "slice_0005.dcm", folder / "copy_of_5.dcm")
    with pytest.raises(InputError, match="same position, copy_of_5.dcm and slice_0005.dcm"):
        read_ct(folder)


def test_slices_of_mixed_sizes_are_listed_by_size(ct, dicom, tmp_path):
    folder = _copy(dicom, tmp_path)
    small = tmp_path / "small"
    write_dicom_series(small, dataclasses.replace(ct, hu_zyx=ct.hu_zyx[:, :90, :100].copy()))
    shutil.copy(small / "slice_0005.dcm", folder / "slice_0005.dcm")
    with pytest.raises(InputError, match="differ in size") as info:
        read_ct(folder)
    assert "22 of 119x104" in info.value.problem and "1 of 100x90 (slice_0005.dcm)" in info.value.problem


def test_a_folder_with_only_a_dicomdir_says_where_the_slices_are_not(dicom, tmp_path):
    media = tmp_path / "media"
    media.mkdir()
    (media / "DICOMDIR").write_bytes(b"\0" * 128 + b"DICM" + b"\0" * 64)
    with pytest.raises(InputError, match="no DICOM series.*only a DICOMDIR"):
        read_ct(media)
    shutil.copytree(dicom, media / "DICOM")
    with pytest.raises(InputError, match="subfolders DICOM are not searched"):
        read_ct(media)


def test_a_series_description_with_a_line_break_stays_on_one_line(ct, tmp_path):
    write_dicom_series(tmp_path / "d", ct, description="supine\nprone")
    (line,) = [s.describe(1) for s in list_series(tmp_path / "d")]
    assert "\n" not in line and "supine\\nprone" in line


# -- CT geometry and content ----------------------------------------------------------------

def test_a_two_slice_ct_is_too_small_for_a_colon(ct, tmp_path):
    slab = dataclasses.replace(ct, hu_zyx=ct.hu_zyx[10:12].copy())
    with pytest.raises(InputError, match="too small to hold a colon.*along z it spans 2 voxels, 2.0 mm"):
        extract_ctc(slab, tmp_path / "out", settings=SETTINGS, progress=False)
    assert not (tmp_path / "out").exists()


def _mha_with(tmp_path: Path, ct: CTVolume, key: str, value: str) -> Path:
    """The CT as an MHA whose header line ``key`` is replaced by ``value``."""
    path = tmp_path / f"{key}.mha"
    write_ct(tmp_path / "plain.mha", ct)
    data = (tmp_path / "plain.mha").read_bytes()
    start = data.index(key.encode())
    end = data.index(b"\n", start)
    path.write_bytes(data[:start] + f"{key} = {value}".encode() + data[end:])
    return path


@pytest.mark.parametrize("key, value, match", [
    ("ElementSpacing", "0.7 0 1", "voxel spacing"),
    ("ElementSpacing", "0.7 -0.8 1", "voxel spacing"),
    ("TransformMatrix", "2 0 0 0 1 0 0 0 1", "not a rotation"),          # scaled: wall area x2
    ("TransformMatrix", "1 0.5 0 0 1 0 0 0 1", "not a rotation"),        # sheared
])
def test_a_header_with_a_broken_geometry_is_refused(ct, tmp_path, key, value, match):
    path = _mha_with(tmp_path, ct, key, value)
    with pytest.raises(InputError, match=match) as info:
        read_ct(path)
    assert info.value.source == str(path)


def test_nan_voxels_and_a_4d_nifti_are_refused(ct, tmp_path):
    import SimpleITK as sitk

    hu = ct.hu_zyx.copy()
    hu[5, 5, 5] = np.nan
    with pytest.raises(InputError, match="1 voxel\\(s\\) NaN"):
        read_ct(_write(tmp_path / "nan.nii.gz", ct, hu, np.float32))
    four = tmp_path / "4d.nii.gz"
    sitk.WriteImage(sitk.JoinSeries([_image(ct, ct.hu_zyx, np.int16)] * 2), str(four))
    with pytest.raises(InputError, match="3D.*got 4D"):
        read_ct(four)


def test_an_all_air_volume_is_not_a_ct(ct, tmp_path):
    air = np.random.default_rng(0).normal(-1000.0, 15.0, ct.hu_zyx.shape)
    with pytest.raises(InputError, match="nearly constant"):
        extract_ctc(dataclasses.replace(ct, hu_zyx=air.astype(np.float32)), tmp_path / "out",
                    settings=SETTINGS, progress=False)


def test_files_that_are_not_images(tmp_path):
    text = tmp_path / "notes.nii.gz"
    text.write_text("not gzip, not NIfTI\n")
    with pytest.raises(InputError, match="no image reader recognises it.*\\.nii\\.gz"):
        read_ct(text)
    empty = tmp_path / "empty.nii.gz"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty \\(0 bytes\\)"):
        read_ct(empty)
    loop = tmp_path / "loop.nii.gz"
    loop.symlink_to(loop.name)
    with pytest.raises(InputError):
        read_ct(loop)


def test_a_fifo_named_as_a_ct_does_not_block(ct, tmp_path):
    # On the command line, so that a reader blocked on the pipe fails by the timeout, not hangs.
    os.mkfifo(tmp_path / "fifo.nii.gz")
    assert "not a regular file" in _cli(tmp_path, "fifo.nii.gz", "--out", "out")
    write_ct(tmp_path / "ct.nii.gz", ct)
    assert "not a regular file" in _cli(tmp_path, "ct.nii.gz", "--lumen-mask", "fifo.nii.gz", "--out", "out")


# -- the command line -----------------------------------------------------------------------

def test_cli_a_ct_with_a_non_utf8_name_is_one_line_and_leaves_nothing(ct, dicom, tmp_path):
    bad = os.fsdecode(b"ct_\xff.nii.gz")
    write_ct(tmp_path / "ct.nii.gz", ct)
    os.rename(tmp_path / "ct.nii.gz", tmp_path / bad)
    err = _cli(tmp_path, bad, "--out", "out")
    assert "not valid UTF-8" in err and "ct_\\udcff" in err
    folder = _copy(dicom, tmp_path)
    os.rename(folder / "slice_0003.dcm", folder / os.fsdecode(b"slice_\xfe.dcm"))
    err = _cli(tmp_path, folder.name, "--out", "out")
    assert "not valid UTF-8" in err and "slice_\\udcfe" in err


@pytest.mark.parametrize("series", ["²", "#²"])
def test_cli_a_series_of_unicode_digits_names_the_option_and_lists_the_series(dicom, tmp_path, series):
    folder = _copy(dicom, tmp_path)
    err = _cli(tmp_path, folder.name, "--series", series, "--out", "out")
    assert err.startswith("error: --series:") and "names no series" in err and "#1 1.2.826" in err


def test_cli_mask_problems_and_an_unwritable_out_are_one_line(ct, tmp_path):
    write_ct(tmp_path / "ct.nii.gz", ct)
    _write(tmp_path / "prob.nii.gz", ct, 0.1 + 0.8 * _air(ct), np.float32)
    err = _cli(tmp_path, "ct.nii.gz", "--lumen-mask", "prob.nii.gz", "--out", "out")
    assert err.startswith("error: prob.nii.gz: holds fractional values")
    err = _cli(tmp_path, "ct.nii.gz", "--lumen-mask", "ct.nii.gz", "--out", "out")
    assert err.startswith("error: ct.nii.gz: values")
    err = _cli(tmp_path, "ct.nii.gz", "--out", "/proc/x")
    assert err.startswith("error: /proc/x:")

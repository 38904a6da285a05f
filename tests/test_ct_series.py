"""DICOM series: a real Siemens series read with the geometry its own header tags give, a choice
among several series (listed without patient fields), and nothing of the header in outputs."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from colonmatch.ctc import CTCSettings, extract_ctc
from colonmatch.errors import InputError
from colonmatch.io.ct import CTVolume, read_ct, write_ct, write_dicom_series
from colonmatch.io.dicom import choose_series, list_series
from colonmatch.run.case import find_case

SIEMENS = Path(__file__).resolve().parents[2] / "shared" / "data" / "dicom_ct_siemens"
needs_siemens = pytest.mark.skipif(not SIEMENS.is_dir(), reason=f"real DICOM test series absent ({SIEMENS})")
# Header fields that say whose scan it is, where and when (patient, study, institution, device,
# UIDs): none of their values may reach an output or a listing.
PRIVATE_TAGS = ("0010|0010", "0010|0020", "0010|0021", "0010|0030", "0008|0020", "0008|0021",
                "0008|0030", "0008|0031", "0008|0050", "0008|0080", "0008|0081", "0008|0090",
                "0008|1010", "0008|1030", "0008|1090", "0008|3010", "0018|1000", "0018|1030",
                "0020|000d", "0020|0052", "0032|1060", "0040|0253")


def _headers(folder: Path) -> list:
    import SimpleITK as sitk

    out = []
    for f in sorted(folder.glob("CT.*")):
        r = sitk.ImageFileReader()
        r.SetFileName(str(f))
        r.ReadImageInformation()
        out.append(r)
    return out


def _floats(reader, tag: str) -> np.ndarray:
    return np.array([float(v) for v in reader.GetMetaData(tag).split("\\")])


def _private_values(folder: Path) -> set[str]:
    first = _headers(folder)[0]
    return {first.GetMetaData(t).strip() for t in PRIVATE_TAGS
            if first.HasMetaDataKey(t) and len(first.GetMetaData(t).strip()) >= 4}


def _phantom(n_slices=14, seed=0) -> CTVolume:
    hu = np.random.default_rng(seed).normal(0.0, 300.0, (n_slices, 30, 36)).clip(-1000, 1000)
    return CTVolume(hu_zyx=hu.astype(np.float32), spacing_xyz=np.array([0.7, 0.8, 1.25]),
                    origin_xyz=np.array([-20.0, 15.0, -300.0]), direction=np.eye(3))


@pytest.fixture(scope="module")
def three_series(tmp_path_factory):
    """The Siemens series beside a 'supine' and a 'prone' phantom of the same slice count."""
    folder = tmp_path_factory.mktemp("dicom") / "three"
    folder.mkdir()
    if SIEMENS.is_dir():
        for f in SIEMENS.glob("CT.*"):
            shutil.copy(f, folder / f.name)
    write_dicom_series(folder / "a", _phantom(seed=1), series_uid_seed=7, description="supine", series_number=3)
    write_dicom_series(folder / "b", _phantom(seed=2), series_uid_seed=8, description="prone", series_number=4)
    for sub in ("a", "b"):             # one flat folder, as a PACS export gives it
        for f in (folder / sub).iterdir():
            f.rename(folder / f"{sub}_{f.name}")
        (folder / sub).rmdir()
    return folder


@needs_siemens
def test_siemens_series_has_the_geometry_of_its_header_tags():
    ct = read_ct(SIEMENS)
    heads = _headers(SIEMENS)
    row, col = _floats(heads[0], "0020|0037").reshape(2, 3)      # ImageOrientationPatient
    normal = np.cross(row, col)
    ipp = np.array([_floats(h, "0020|0032") for h in heads])      # ImagePositionPatient
    ipp = ipp[np.argsort(ipp @ normal)]
    dy, dx = _floats(heads[0], "0028|0030")                        # PixelSpacing: rows, columns
    dz = np.diff(ipp @ normal)
    assert np.ptp(dz) < 1e-6                                       # evenly spaced: 2 mm
    size = (int(heads[0].GetMetaData("0028|0011")), int(heads[0].GetMetaData("0028|0010")), len(heads))
    assert ct.shape_xyz == size == (512, 512, 20)
    np.testing.assert_allclose(ct.spacing_xyz, [dx, dy, dz[0]], atol=1e-6)
    np.testing.assert_allclose(ct.origin_xyz, ipp[0], atol=1e-4)
    np.testing.assert_allclose(ct.direction, np.stack([row, col, normal], 1), atol=1e-6)
    # HU = stored value x slope + intercept: each slice's extremes are the tags' (0028|0106/7).
    by_z = {round(float(_floats(h, "0020|0032") @ normal), 3): h for h in heads}
    for k, z in enumerate(sorted(by_z)):
        h = by_z[z]
        slope, icpt = float(h.GetMetaData("0028|1053")), float(h.GetMetaData("0028|1052"))
        lo, hi = (float(h.GetMetaData(t)) * slope + icpt for t in ("0028|0106", "0028|0107"))
        assert (ct.hu_zyx[k].min(), ct.hu_zyx[k].max()) == (lo, hi)


def test_write_dicom_series_gives_distinct_uids_and_the_description(tmp_path):
    write_dicom_series(tmp_path / "a", _phantom(), series_uid_seed=1, description="supine")
    write_dicom_series(tmp_path / "b", _phantom(), series_uid_seed=2)
    (a,), (b,) = list_series(tmp_path / "a"), list_series(tmp_path / "b")
    assert a.uid != b.uid and a.uid.startswith("1.2.826.0.1.3680043.2.1125.")
    assert (a.description, b.description) == ("supine", "colonmatch synthetic phantom")
    assert (a.n_slices, a.size_xy, a.modality, a.number) == (14, (36, 30), "CT", None)


@needs_siemens
def test_several_series_without_a_choice_fail_listing_them_without_patient_fields(three_series):
    with pytest.raises(InputError, match="holds 3 DICOM series") as info:
        read_ct(three_series)
    text = str(info.value)
    for shown in ('"CT Body 3.0" 20 slices 512x512', '"supine" 14 slices 36x30', '"prone" 14 slices',
                  "--series", "number 3", "#3"):
        assert shown in text
    leaked = [v for v in _private_values(SIEMENS) | {"PHANTOM^COLONMATCH", "20000101"} if v in text]
    assert not leaked


@needs_siemens
def test_series_is_chosen_by_uid_prefix_number_or_position(three_series):
    found = list_series(three_series)
    assert [s.description for s in found] == ["CT Body 3.0", "supine", "prone"]   # by UID: "" first
    supine = found[1]
    for key in (supine.uid, supine.uid[:-2], "3", "#2"):
        assert choose_series(three_series, key) == supine
    ct = read_ct(three_series, series="4")
    np.testing.assert_allclose(ct.hu_zyx, np.rint(_phantom(seed=2).hu_zyx))      # int16 on disk
    np.testing.assert_allclose(ct.spacing_xyz, [0.7, 0.8, 1.25], atol=1e-6)
    assert read_ct(three_series, series="#1").shape_xyz == (512, 512, 20)
    for bad, why in (("1.2.826.0.1.3680043.2.1125", "names 2 series"), ("9", "names no series"),
                     ("#4", "names no series"), ("2.25.1", "names no series")):
        with pytest.raises(InputError, match=why) as info:
            read_ct(three_series, series=bad)
        assert info.value.source == "--series" and '"prone"' in str(info.value)


def test_one_series_reads_as_before_and_series_needs_a_folder(tmp_path):
    write_dicom_series(tmp_path / "dcm", _phantom(), series_uid_seed=3)
    ct = read_ct(tmp_path / "dcm")
    assert ct.shape_xyz == (36, 30, 14)
    write_ct(tmp_path / "ct.nii.gz", ct)
    with pytest.raises(InputError, match="not a DICOM folder"):
        read_ct(tmp_path / "ct.nii.gz", series="#1")


def test_a_missing_slice_in_the_chosen_series_is_an_error(tmp_path):
    folder = tmp_path / "gap"
    write_dicom_series(folder, _phantom(), series_uid_seed=4)
    (folder / "slice_0006.dcm").unlink()
    with pytest.raises(InputError, match="not evenly spaced"):
        read_ct(folder)


def test_list_series_and_a_missing_choice_on_the_command_line(tmp_path):
    from colonmatch.cli import _register, app

    _register()
    folder = tmp_path / "dcm"
    write_dicom_series(folder, _phantom(seed=1), series_uid_seed=11, description="supine", series_number=2)
    write_dicom_series(tmp_path / "p", _phantom(seed=2), series_uid_seed=12, description="prone", series_number=5)
    for f in (tmp_path / "p").iterdir():
        f.rename(folder / f"p_{f.name}")
    res = CliRunner().invoke(app, ["ctc", str(folder), "--list-series"])
    assert res.exit_code == 0, res.output
    lines = res.output.strip().splitlines()
    assert lines[0] == "2 DICOM series in dcm:" and len(lines) == 3
    assert '"supine" 14 slices 36x30' in lines[1] and "number 5" in lines[2]
    assert "PHANTOM" not in res.output and "20000101" not in res.output
    res = CliRunner().invoke(app, ["ctc", str(folder), "--out", str(tmp_path / "out")])
    assert res.exit_code != 0 and isinstance(res.exception, InputError)
    assert "--series" in str(res.exception) and not (tmp_path / "out").exists()


@needs_siemens
def test_ctc_on_the_chosen_siemens_series_leaks_no_header_field(three_series, tmp_path):
    out = tmp_path / "ctc"
    result = extract_ctc(three_series, out, series="#1", progress=False,
                         settings=CTCSettings(n_patches=30, patch_radius_mm=10.0))
    report = json.loads((out / "ctc.json").read_text(encoding="utf-8"))
    assert report["ct"]["shape_xyz"] == [512, 512, 20] and report["lumen"]["mask"] == "built-in"
    assert report["ct"]["origin_xyz"] == pytest.approx([-249.51171875, -437.51171875, -804.5])
    assert len(result.patches) == 30
    secrets = _private_values(SIEMENS) | {"CT Body 3.0", "SIEMENS", "Basel"}
    assert {"20221208", "Petersgraben\r\nBasel\r\nDistrict\r\nCHE"} <= secrets   # the test sees them
    blobs = {p.name: p.read_bytes() for p in out.iterdir()}
    with zipfile.ZipFile(out / "patches.npz") as z:
        blobs.update({f"patches.npz:{n}": z.read(n) for n in z.namelist()})
    leaks = [(name, s) for name, data in blobs.items() for s in secrets
             if s.encode() in data or s.encode("utf-32-le") in data]
    assert not leaks


def test_case_folder_passes_the_series_on(tmp_path):
    (tmp_path / "ct_dicom").mkdir()
    (tmp_path / "frames").mkdir()
    (tmp_path / "intrinsics.json").write_text("{}", encoding="utf-8")
    case = find_case(tmp_path, series="#2")
    assert (case.ct, case.series, case.lumen_mask) == (tmp_path / "ct_dicom", "#2", None)
    assert find_case(tmp_path).series is None

"""Every input is checked in full, at the one place that reads its format.

Each bad input is made here (no checked-in files) and given to the command line, which must
exit 2 with one line on stderr naming the input and the problem, and leave no output folder.
Library-level tests pin the readers themselves where that is clearer.
"""

from __future__ import annotations

import gzip
import json
import sys

import cv2
import numpy as np
import pytest

from colonmatch.errors import InputError

W, H = 32, 24          # tiny frames: 16 x 12 after the upper field and half size
K_JSON = {"width": W, "height": H, "fx": 30.0, "fy": 30.0, "cx": 15.5, "cy": 11.5,
          "model": "pinhole", "dist": []}


def _cli(monkeypatch, capfd, args, *, names, says, out) -> str:
    """Run ``colonmatch ARGS`` through ``main``; assert exit 2, one stderr line naming
    ``names`` and saying ``says``, and no ``out``. Returns the line."""
    from colonmatch.cli import main

    monkeypatch.setattr(sys, "argv", ["colonmatch", *map(str, args)])
    with pytest.raises(SystemExit) as exit_:
        main()
    err = [ln for ln in capfd.readouterr().err.splitlines() if ln.strip()]
    assert exit_.value.code == 2, err
    assert len(err) == 1, err
    assert str(names) in err[0] and says in err[0], err[0]
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")]
    return err[0]


# --- 1. CT ------------------------------------------------------------------------------------

def _ct_image(*, dtype=np.int16, spacing=(0.7, 0.7, 1.0), shape=(20, 20, 20)):
    import SimpleITK as sitk

    hu = np.random.default_rng(0).normal(-300.0, 400.0, shape)
    image = sitk.GetImageFromArray(hu.astype(dtype))
    image.SetSpacing(spacing)
    image.SetOrigin((-7.0, -7.0, -10.0))
    return image


def _write(image, path, *, compress=True):
    import SimpleITK as sitk

    sitk.WriteImage(image, str(path), useCompression=compress)
    return path


def _truncate(path, fraction=0.6):
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * fraction)])
    return path


def _short_gzip(path):
    """A complete gzip stream whose NIfTI payload is short (a file cut, then recompressed)."""
    raw = gzip.decompress(path.read_bytes())
    path.write_bytes(gzip.compress(raw[:-2000]))
    return path


def _nan_ct(path):
    image = _ct_image(dtype=np.float32)
    import SimpleITK as sitk

    hu = sitk.GetArrayFromImage(image)
    hu[5, 6, 7] = np.nan
    out = sitk.GetImageFromArray(hu)
    out.CopyInformation(image)
    return _write(out, path)


CT_CASES = {
    "truncated_gzip": (lambda p: _truncate(_write(_ct_image(), p / "ct.nii.gz")), "truncated"),
    "short_payload": (lambda p: _short_gzip(_write(_ct_image(), p / "ct.nii.gz")), "truncated"),
    "truncated_nii": (lambda p: _truncate(_write(_ct_image(), p / "ct.nii", compress=False)),
                      "truncated"),
    "truncated_mha": (lambda p: _truncate(_write(_ct_image(), p / "ct.mha", compress=False)),
                      "truncated"),
    "nan_hu": (lambda p: _nan_ct(p / "ct.nii.gz"), "1 voxel(s) NaN"),   # SimpleITK reads 0
    "nan_hu_mha": (lambda p: _nan_ct(p / "ct.mha"), "1 voxel(s) NaN"),
    "huge_spacing": (lambda p: _write(_ct_image(spacing=(1e6, 1.0, 1.0)), p / "ct.nii.gz"),
                     "spacing"),
    "tiny_spacing": (lambda p: _write(_ct_image(spacing=(1e-4, 0.7, 1.0)), p / "ct.mha"),
                     "spacing"),
}


@pytest.mark.parametrize("case", list(CT_CASES))
def test_ctc_rejects_a_bad_ct(case, tmp_path, monkeypatch, capfd):
    make, says = CT_CASES[case]
    ct = make(tmp_path)
    _cli(monkeypatch, capfd, ["ctc", ct, "--out", tmp_path / "out"], names=ct, says=says,
         out=tmp_path / "out")


def test_read_ct_checks_the_header_before_allocating(tmp_path):
    """A header asking for 2^33 voxels fails on the header: nothing is read or allocated."""
    from colonmatch.io.ct import read_ct
    from colonmatch.io.ct_integrity import MAX_VOXELS

    path = _write(_ct_image(), tmp_path / "ct.nii", compress=False)
    data = bytearray(path.read_bytes())
    data[42:48] = np.array([2048, 2048, 2048], "<i2").tobytes()    # dim[1..3] of NIfTI-1
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="voxels") as info:
        read_ct(path)
    assert 2048**3 > MAX_VOXELS and info.value.source == str(path)


def test_read_ct_accepts_complete_files_of_every_format(tmp_path):
    from colonmatch.io.ct import read_ct

    image = _ct_image()
    for name, compress in [("a.nii.gz", True), ("a.nii", False), ("a.mha", True), ("b.mha", False),
                           ("a.mhd", False), ("a.nrrd", True)]:
        ct = read_ct(_write(image, tmp_path / name, compress=compress))
        assert ct.hu_zyx.shape == (20, 20, 20)
        assert np.allclose(ct.spacing_xyz, (0.7, 0.7, 1.0))


def test_read_ct_reads_a_dicom_series(tmp_path):
    from colonmatch.io.ct import read_ct, write_dicom_series

    ct = read_ct(_write(_ct_image(), tmp_path / "ct.nii.gz"))
    write_dicom_series(tmp_path / "dcm", ct)
    back = read_ct(tmp_path / "dcm")
    assert back.hu_zyx.shape == ct.hu_zyx.shape and np.allclose(back.spacing_xyz, ct.spacing_xyz)


def test_a_volume_given_as_an_array_is_checked_too(tmp_path):
    import dataclasses

    from colonmatch.ctc import extract_ctc
    from colonmatch.io.ct import read_ct

    ct = read_ct(_write(_ct_image(), tmp_path / "ct.nii.gz"))
    hu = ct.hu_zyx.copy()
    hu[1, 2, 3] = np.inf
    with pytest.raises(InputError, match="NaN or infinite"):
        extract_ctc(dataclasses.replace(ct, hu_zyx=hu), tmp_path / "out")
    with pytest.raises(InputError, match="spacing"):
        extract_ctc(dataclasses.replace(ct, spacing_xyz=np.array([0.7, 0.7, 50.0])), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_read_ct_names_a_truncated_mhd_data_file(tmp_path):
    from colonmatch.io.ct import read_ct

    header = _write(_ct_image(), tmp_path / "ct.mhd", compress=False)
    _truncate(tmp_path / "ct.raw")
    with pytest.raises(InputError, match="truncated.*ct.raw"):
        read_ct(header)


# --- 2. Frames --------------------------------------------------------------------------------

def _texture(i: int, shift: int = 0, size=(H, W)) -> np.ndarray:
    """A textured frame, the texture moved ``shift`` pixels to the right."""
    rng = np.random.default_rng(7)
    big = cv2.GaussianBlur(rng.integers(30, 220, (size[0], size[1] + 64), dtype=np.uint8), (0, 0), 1)
    return np.ascontiguousarray(big[:, 32 - shift:32 - shift + size[1]])


def _frames(folder, n=8, *, moving=True, names=None, odd=None):
    folder.mkdir(exist_ok=True)
    for i in range(n):
        img = _texture(i, shift=i if moving else 0)
        if odd == i:
            img = cv2.resize(img, (W + 2, H))
        cv2.imwrite(str(folder / (names(i) if names else f"{i:06d}.png")), img)
    return folder


def _intrinsics(path, **fields):
    path.write_text(json.dumps({**K_JSON, **fields}))
    return path


def test_frames_are_taken_in_natural_order(tmp_path):
    """0.png, 1.png, ..., 10.png: 10 comes last, not after 1."""
    from colonmatch.io.video import natural_key, read_raw_frames

    folder = tmp_path / "f"
    folder.mkdir()
    for i in range(11):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((H, W), 10 + 20 * i, np.uint8))
    got = [int(img[0, 0]) for img in read_raw_frames(folder)]
    assert got == [10 + 20 * i for i in range(11)]
    assert sorted(["f10.png", "f9.png", "f1.png"], key=natural_key) == ["f1.png", "f9.png", "f10.png"]


def test_frames_of_different_sizes(tmp_path, monkeypatch, capfd):
    frames = _frames(tmp_path / "frames", odd=3)
    K = _intrinsics(tmp_path / "K.json")
    line = _cli(monkeypatch, capfd, ["reconstruct", frames, "--intrinsics", K, "--out", tmp_path / "out"],
                names=frames / "000003.png", says="share one size", out=tmp_path / "out")
    assert f"{W + 2}×{H}" in line and "000000.png" in line


def test_identical_frames_have_no_motion(tmp_path, monkeypatch, capfd):
    frames = _frames(tmp_path / "frames", n=16, moving=False)
    K = _intrinsics(tmp_path / "K.json")
    _cli(monkeypatch, capfd, ["reconstruct", frames, "--intrinsics", K, "--out", tmp_path / "out"],
         names=frames, says="no motion: the 16 frames are identical", out=tmp_path / "out")


# --- 3. Intrinsics ----------------------------------------------------------------------------

INTRINSICS_CASES = {                     # file text -> what the message must say
    "null": ("null", "got null"),
    "number": ("3", "got int"),
    "infinity_file": ("Infinity", "got float"),
    "tiny_fx": (json.dumps({**K_JSON, "fx": 1e-300}), "fx 1e-300"),
    "nan_fx": (json.dumps({**K_JSON, "fx": float("nan")}), "fx must be finite"),
    "inf_fy": (json.dumps({**K_JSON, "fy": float("inf")}), "fy must be finite"),
    "bool_width": (json.dumps({**K_JSON, "width": True}), "width must be a number"),
    "fractional_width": (json.dumps({**K_JSON, "width": 480.7}), "width must be a whole number"),
    "string_fx": (json.dumps({**K_JSON, "fx": "30"}), "fx must be a number"),
    "nan_cx": (json.dumps({**K_JSON, "cx": float("nan")}), "cx must be finite"),
    "far_cy": (json.dumps({**K_JSON, "cy": 1e6}), "cy 1e+06"),
    "zero_height": (json.dumps({**K_JSON, "height": 0}), "height must be 1-"),
    "bad_dist": (json.dumps({**K_JSON, "model": "opencv", "dist": [0.1, float("nan"), 0, 0]}),
                 "dist must be finite"),
    "dist_count": (json.dumps({**K_JSON, "model": "opencv", "dist": [0.1, 0.0, 0.0]}),
                   "coefficients, got 3"),
}


@pytest.mark.parametrize("case", list(INTRINSICS_CASES))
def test_reconstruct_rejects_bad_intrinsics(case, tmp_path, monkeypatch, capfd):
    text, says = INTRINSICS_CASES[case]
    frames = _frames(tmp_path / "frames", n=2)
    K = tmp_path / "K.json"
    K.write_text(text)
    _cli(monkeypatch, capfd, ["reconstruct", frames, "--intrinsics", K, "--out", tmp_path / "out"],
         names=K, says=says, out=tmp_path / "out")


def test_intrinsics_accept_whole_floats_and_keep_good_values():
    from colonmatch.io.intrinsics import intrinsics_from_json

    k = intrinsics_from_json({**K_JSON, "width": 32.0, "dist": [0.0, 0.0]}, source="K.json")
    assert (k.width, k.height, k.fx, k.cx) == (32, 24, 30.0, 15.5) and isinstance(k.width, int)
    with pytest.raises(InputError, match="pinhole model takes no distortion"):
        intrinsics_from_json({**K_JSON, "dist": [0.1, 0.0, 0.0, 0.0]}, source="K.json")


# --- 4. TUM trajectories ----------------------------------------------------------------------

def _tum(path, stamps, *, q=(0.0, 0.0, 0.0, 1.0), t=None):
    rows = [f"{s} {i * 0.5} 0 0 {' '.join(map(str, q))}" for i, s in enumerate(stamps)]
    if t is not None:
        rows[t[0]] = rows[t[0]].replace(f"{t[0] * 0.5} 0 0", t[1], 1)
    path.write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(rows) + "\n")
    return path


TUM_CASES = {
    "reversed": (lambda p: _tum(p, [0.0, 0.04, 0.08, 0.06]), "line 5: timestamp 0.06 is not after"),
    "repeated": (lambda p: _tum(p, [0.0, 0.04, 0.04, 0.12]), "line 4: timestamp 0.04 is not after"),
    "nan": (lambda p: _tum(p, [0.0, 0.04, 0.08, 0.12], t=(2, "nan 0 0")), "line 4: holds NaN"),
    "zero_quaternion": (lambda p: _tum(p, [0.0, 0.04, 0.08, 0.12], q=(0, 0, 0, 0)),
                        "line 2: quaternion qx qy qz qw has length 0"),
}


@pytest.mark.parametrize("case", list(TUM_CASES))
def test_reconstruct_rejects_a_bad_trajectory(case, tmp_path, monkeypatch, capfd):
    make, says = TUM_CASES[case]
    frames = _frames(tmp_path / "frames", n=4)
    K = _intrinsics(tmp_path / "K.json")
    traj = make(tmp_path / "traj.txt")
    _cli(monkeypatch, capfd, ["reconstruct", frames, "--intrinsics", K, "--poses", traj,
                              "--out", tmp_path / "out"], names=traj, says=says, out=tmp_path / "out")


def test_read_tum_keeps_a_good_trajectory(tmp_path):
    from colonmatch.io.trajectory import read_tum

    stamps, T = read_tum(_tum(tmp_path / "t.txt", [0.0, 0.04, 0.08]))
    assert np.allclose(stamps, [0.0, 0.04, 0.08]) and T.shape == (3, 4, 4)
    assert np.allclose(T[2, :3, 3], [1.0, 0.0, 0.0])


# --- 5. Annotations ---------------------------------------------------------------------------

ANNOTATION_CASES = {
    "huge_diameter": ("1,0,0,0,1e308\n", "line 2: diameter_mm 1e+308 is outside 0.5-100 mm"),
    "zero_diameter": ("1,0,0,0,0\n", "diameter_mm 0 is outside"),
    "inf_diameter": ("1,0,0,0,inf\n", "line 2: diameter_mm is not finite"),
    "nan_coordinate": ("1,0,nan,0,6\n", "line 2: y is not finite"),
    "outside_the_ct": ("1,0,0,80,6\n", "lies outside the CT"),
}


@pytest.mark.parametrize("case", list(ANNOTATION_CASES))
def test_ctc_rejects_bad_annotations(case, tmp_path, monkeypatch, capfd):
    row, says = ANNOTATION_CASES[case]
    ct = _write(_ct_image(), tmp_path / "ct.nii.gz")
    csv = tmp_path / "report.csv"
    csv.write_text("polyp_id,x,y,z,diameter_mm\n" + row)
    _cli(monkeypatch, capfd, ["ctc", ct, "--annotations", csv, "--out", tmp_path / "out"],
         names=csv, says=says, out=tmp_path / "out")


def test_truth_json_polyps_are_checked(tmp_path):
    from colonmatch.ctc import read_annotations

    path = tmp_path / "truth.json"
    for polyp, says in [({"id": 1, "base_center": [0, 0, 0], "diameter_mm": 1e308}, "outside 0.5-100"),
                        ({"id": 1, "base_center": [0, float("nan"), 0], "diameter_mm": 6},
                         "not finite"),
                        ({"id": True, "base_center": [0, 0, 0], "diameter_mm": 6}, "integer"),
                        ({"id": 1.5, "base_center": [0, 0, 0], "diameter_mm": 6}, "integer")]:
        path.write_text(json.dumps({"polyps": [polyp]}))
        with pytest.raises(InputError, match=says) as info:
            read_annotations(path)
        assert info.value.source == str(path)


# --- 6. Patches and 7. clouds (score) ---------------------------------------------------------

def _ctc_dir(folder, *, break_it=None):
    from colonmatch.ctc import PatchSet, write_patches

    rng = np.random.default_rng(0)
    pts = [np.c_[rng.uniform(-5, 5, (30, 2)), rng.normal(0, 0.2, 30)] + [20.0 * i, 0, 0]
           for i in range(3)]
    points = np.concatenate(pts).astype(np.float32)
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1)).astype(np.float32)
    centres = np.array([p.mean(0) for p in pts])
    if break_it == "centre":
        centres[1, 2] = np.nan
    if break_it == "points":
        points[40, 0] = np.nan
    folder.mkdir()
    write_patches(folder, PatchSet(
        centers_mm=centres, normals=np.tile([0.0, 0.0, 1.0], (3, 1)),
        labels=np.array(["polyp", "wall", "wall"]), polyp_ids=np.array([1, -1, -1]),
        offsets=np.array([0, 30, 60, 90]), points_mm=points, all_point_normals=normals,
        radius_mm=5.0, settings_json="{}"))
    return folder


def _cloud(path, points):
    import open3d as o3d

    o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(np.asarray(points, float))))
    return path


def _surface_points(n=60):
    rng = np.random.default_rng(1)
    return np.c_[rng.uniform(-5, 5, (n, 2)), rng.normal(0, 0.2, n)]


@pytest.mark.parametrize("broken,says", [("centre", "centers_mm row 1 holds NaN"),
                                         ("points", "points_mm row 40 holds NaN")])
def test_score_rejects_nan_patches(broken, says, tmp_path, monkeypatch, capfd):
    ctc = _ctc_dir(tmp_path / "ctc", break_it=broken)
    cloud = _cloud(tmp_path / "cloud.ply", _surface_points())
    _cli(monkeypatch, capfd, ["score", cloud, ctc, "--out", tmp_path / "out"],
         names=ctc / "patches.npz", says=says, out=tmp_path / "out")


CLOUD_CASES = {
    "huge": (lambda: np.r_[_surface_points(), [[1e39, 0.0, 0.0]]], "beyond 1e+07"),
    "few_distinct": (lambda: np.tile([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], (20, 1)),
                     "only 3 distinct points among 60"),
}


@pytest.mark.parametrize("case", list(CLOUD_CASES))
def test_score_rejects_a_bad_cloud(case, tmp_path, monkeypatch, capfd):
    make, says = CLOUD_CASES[case]
    ctc = _ctc_dir(tmp_path / "ctc")
    cloud = _cloud(tmp_path / "cloud.ply", make())
    _cli(monkeypatch, capfd, ["score", cloud, ctc, "--out", tmp_path / "out"],
         names=cloud, says=says, out=tmp_path / "out")


def test_validate_cloud_bounds_and_distinct_points():
    from colonmatch.io.cloud import validate_cloud

    P, _ = validate_cloud(_surface_points() * 1e6)             # large but sane: accepted
    assert P.shape == (60, 3)
    with pytest.raises(InputError, match="beyond"):
        validate_cloud(np.r_[_surface_points(), [[0.0, -2e7, 0.0]]], source="c.ply")


# --- 8. Settings ------------------------------------------------------------------------------

RECON_OPTIONS = [(["--stride", "0"], "--stride"), (["--views", "1"], "--views"),
                 (["--planes", "2"], "--planes"), (["--depth-range", "5", "1"], "--depth-range"),
                 (["--depth-range", "0", "5"], "--depth-range"), (["--seed", "-1"], "--seed")]


@pytest.mark.parametrize("option,name", RECON_OPTIONS, ids=[" ".join(o) for o, _ in RECON_OPTIONS])
def test_reconstruct_rejects_bad_options(option, name, tmp_path, monkeypatch, capfd):
    frames = _frames(tmp_path / "frames", n=2)
    K = _intrinsics(tmp_path / "K.json")
    _cli(monkeypatch, capfd, ["reconstruct", frames, "--intrinsics", K, "--out", tmp_path / "out",
                              *option], names=name, says="", out=tmp_path / "out")


@pytest.mark.parametrize("option,name", [(["--workers", "0"], "--workers"),
                                         (["--seed", "-1"], "--seed")])
def test_score_rejects_bad_options(option, name, tmp_path, monkeypatch, capfd):
    ctc = _ctc_dir(tmp_path / "ctc")
    cloud = _cloud(tmp_path / "cloud.ply", _surface_points())
    _cli(monkeypatch, capfd, ["score", cloud, ctc, "--out", tmp_path / "out", *option],
         names=name, says="", out=tmp_path / "out")


@pytest.mark.parametrize("option,name", [(["--patches", "0"], "--patches"),
                                         (["--patch-radius", "0"], "--patch-radius"),
                                         (["--patch-radius", "inf"], "--patch-radius")])
def test_ctc_rejects_bad_options(option, name, tmp_path, monkeypatch, capfd):
    ct = _write(_ct_image(), tmp_path / "ct.nii.gz")
    _cli(monkeypatch, capfd, ["ctc", ct, "--out", tmp_path / "out", *option],
         names=name, says="", out=tmp_path / "out")


def test_settings_dataclasses_check_themselves():
    from colonmatch.recon import ReconSettings
    from colonmatch.registration.settings import ScoreSettings

    with pytest.raises(InputError, match="--stride"):
        ReconSettings(ref_stride=0)
    with pytest.raises(InputError, match="--stride"):
        ReconSettings(ref_stride=2.5)
    with pytest.raises(InputError, match="--workers"):
        ScoreSettings(workers=0)
    with pytest.raises(InputError, match="--workers"):
        ScoreSettings(workers=True)
    assert ScoreSettings(workers=np.int64(3)).workers == 3


# --- found by trying further bad inputs ----------------------------------------------------------

def test_an_empty_dicom_folder_and_a_broken_video_give_one_line(tmp_path, monkeypatch, capfd):
    """GDCM's and FFmpeg's own warnings on stderr no longer bury the error line."""
    (tmp_path / "dicom").mkdir()
    (tmp_path / "dicom" / "notes.txt").write_text("not a slice")
    _cli(monkeypatch, capfd, ["ctc", tmp_path / "dicom", "--out", tmp_path / "o"],
         names=tmp_path / "dicom", says="no DICOM series", out=tmp_path / "o")
    (tmp_path / "v.mp4").write_bytes(b"")
    (tmp_path / "k.json").write_text(json.dumps(K_JSON))
    monkeypatch.delenv("OPENCV_FFMPEG_LOGLEVEL", raising=False)
    _cli(monkeypatch, capfd, ["reconstruct", tmp_path / "v.mp4", "--intrinsics", tmp_path / "k.json",
                              "--out", tmp_path / "o"],
         names=tmp_path / "v.mp4", says="no frames", out=tmp_path / "o")


def test_odd_arguments_are_named(tmp_path, monkeypatch, capfd):
    (tmp_path / "cloud_dir").mkdir()
    (tmp_path / "ctc").mkdir()
    _cli(monkeypatch, capfd, ["score", tmp_path / "cloud_dir", tmp_path / "ctc", "--out", tmp_path / "o"],
         names=tmp_path / "cloud_dir", says="is a folder, not a point-cloud file",
         out=tmp_path / "o")
    _cli(monkeypatch, capfd, ["view", tmp_path, "--port", "70000"], names="--port",
         says="0-65535", out=tmp_path / "o")
    (tmp_path / "case").mkdir()
    (tmp_path / "case" / "ct.nii.gz").write_bytes(b"")
    (tmp_path / "case" / "video.mp4").write_bytes(b"")
    (tmp_path / "case" / "intrinsics.json").write_text(json.dumps(K_JSON))
    _cli(monkeypatch, capfd, ["run", tmp_path / "case", "--out", tmp_path / "o", "--poses", "gtt"],
         names="--poses", says="neither a pose mode", out=tmp_path / "o")


def test_a_method_named_twice_is_scored_once():
    from colonmatch.registration.settings import ScoreSettings
    from colonmatch.scoring import score
    from tests.fixtures.synthetic.colon import cut_oc_view, extract_patches, synthetic_colon

    colon = synthetic_colon(3, length_mm=60.0, n_polyps=1)
    patches = extract_patches(colon, n_patches=4, radius_mm=15.0)
    view = cut_oc_view(colon.mesh, colon.polyp_centers[0], colon.polyp_normals[0], seed=5,
                       n_points=300)
    t = score(view.points, patches, methods=("cpd", "cpd"), normals=view.normals,
              settings=ScoreSettings(progress=False))
    assert t.method_names == ("cpd",)

"""`colonmatch calibrate` (colonmatch.calib): a camera recovered from rendered checkerboards.

The renders (tests/fixtures/checkerboard.py) are exact ray casts through a known camera, so the
calibration is compared with the truth: fx, fy, cx, cy within 0.5 %, the distortion within
1 px of the true one over the pixels the board covered, RMS reprojection under 0.1 px. The
OpenCV YAML/XML import is checked against files written by ``cv2.FileStorage`` itself.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import tests.fixtures.checkerboard as cb
from colonmatch.calib import calibrate, calibrate_to_file
from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics, read_intrinsics, read_intrinsics_record

BOARD, SQUARE_MM, N_VIEWS = (9, 6), 10.0, 15
REL_TOL = 0.005          # fx, fy, cx, cy within 0.5 %
RMS_MAX_PX = 0.1         # the renders' corners are found to ~0.05 px
DIST_TOL_PX = 1.0        # the true opencv distortion moves corners by up to ~60 px


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """{model: (views, frames folder)}: 15 seeded views of a 9x6 board by each model's camera."""
    out = {}
    for model in ("pinhole", "opencv", "fisheye"):
        views = cb.render_checkerboard(model=model, board=BOARD, square_mm=SQUARE_MM,
                                       n_views=N_VIEWS, seed=0)
        folder = cb.write_checkerboard(tmp_path_factory.mktemp(model), views)
        out[model] = (views, folder / "frames")
    return out


def _cli(monkeypatch, capfd, args) -> tuple[int, list[str], list[str]]:
    """Run ``colonmatch ARGS`` through ``main``: (exit code, stdout lines, stderr lines)."""
    from colonmatch.cli import main

    monkeypatch.setattr(sys, "argv", ["colonmatch", *map(str, args)])
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = exc.code or 0
    cap = capfd.readouterr()
    return code, cap.out.splitlines(), [ln for ln in cap.err.splitlines() if ln.strip()]


def _distortion_error_px(true: Intrinsics, fit: Intrinsics, mask: np.ndarray) -> float:
    """Largest difference (px) between the true and fitted distortion over the pixels in
    ``mask``: each pixel's true ray projected by the true K with either distortion."""
    v, u = np.nonzero(mask[::4, ::4])
    rays = cb.pixel_rays(true, u * 4.0, v * 4.0)
    same_k = dataclasses.replace(fit, fx=true.fx, fy=true.fy, cx=true.cx, cy=true.cy)
    return float(np.linalg.norm(cb.project(rays, same_k) - cb.project(rays, true), axis=1).max())


# --- the renderer is exact -------------------------------------------------------------------

@pytest.mark.parametrize("model", ["opencv", "fisheye"])
def test_renderer_inverts_opencv_projection(model):
    k = cb.default_camera(model)
    u, v = np.meshgrid(np.linspace(0, k.width - 1, 41), np.linspace(0, k.height - 1, 31))
    rays = cb.pixel_rays(k, u, v).reshape(-1, 3)
    assert np.isfinite(rays).all()
    back = cb.project(rays, k)                       # OpenCV's own projection
    assert np.abs(back - np.stack([u.ravel(), v.ravel()], -1)).max() < 1e-8


def test_rendered_corners_are_where_the_camera_puts_them(rendered):
    views, _ = rendered["opencv"]
    for img, truth in zip(views.images, views.corners_px, strict=True):
        ok, found = cv2.findChessboardCorners(img, BOARD)
        assert ok
        found = cv2.cornerSubPix(img, found, (5, 5), (-1, -1),
                                 (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4))
        found = found.reshape(-1, 2)
        if np.linalg.norm(found[0] - truth[0]) > np.linalg.norm(found[0] - truth[-1]):
            found = found[::-1]                      # the board's 180-degree symmetry
        assert np.sqrt(np.mean(np.sum((found - truth) ** 2, -1))) < 0.15


# --- calibration recovers the camera ---------------------------------------------------------

@pytest.mark.parametrize("model", ["pinhole", "opencv", "fisheye"])
def test_calibration_recovers_the_camera(rendered, model):
    views, frames = rendered[model]
    res = calibrate(frames, board=BOARD, square_mm=SQUARE_MM, model=model)
    k, true = res.intrinsics, views.intrinsics
    assert (res.n_views, res.n_found, res.n_frames) == (N_VIEWS, N_VIEWS, N_VIEWS)
    assert res.frames == tuple(range(N_VIEWS))
    assert (k.model, k.width, k.height) == (model, true.width, true.height)
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(k, name) == pytest.approx(getattr(true, name), rel=REL_TOL), name
    assert 0 < res.rms_px < RMS_MAX_PX
    assert len(res.per_view_rms_px) == N_VIEWS and max(res.per_view_rms_px) < 2 * RMS_MAX_PX
    if model == "pinhole":
        assert k.dist == ()
    else:
        covered = (views.images != cb.BACKGROUND).any(0)
        assert _distortion_error_px(true, k, covered) < DIST_TOL_PX
        assert len(k.dist) == (4 if model == "fisheye" else 5)
        assert k.dist[0] == pytest.approx(true.dist[0], rel=0.05)        # k1


def test_wrong_model_fits_worse(rendered):
    """The pinhole model cannot explain the barrel distortion: its RMS is many times larger."""
    _, frames = rendered["opencv"]
    right = calibrate(frames, board=BOARD, square_mm=SQUARE_MM, model="opencv")
    wrong = calibrate(frames, board=BOARD, square_mm=SQUARE_MM, model="pinhole")
    assert wrong.rms_px > 10 * right.rms_px


def test_video_input_with_step(tmp_path):
    views = cb.render_checkerboard(model="opencv", board=BOARD, square_mm=SQUARE_MM, n_views=8,
                                   seed=3)
    cb.write_checkerboard(tmp_path, views, video=True, hold=2)       # each view twice
    res = calibrate(tmp_path / "video.mp4", board=BOARD, square_mm=SQUARE_MM, step=2)
    assert res.frames == tuple(range(0, 16, 2)) and res.n_frames == 8
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(res.intrinsics, name) == pytest.approx(getattr(views.intrinsics, name),
                                                              rel=REL_TOL), name
    assert res.rms_px < 2 * RMS_MAX_PX             # H.264 (CRF 12) blurs the corners a little


def test_max_views_spreads_over_the_source(rendered):
    _, frames = rendered["pinhole"]
    res = calibrate(frames, board=BOARD, square_mm=SQUARE_MM, model="pinhole", max_views=5)
    assert res.frames == (0, 4, 7, 10, 14) and res.n_found == N_VIEWS


# --- the command line ------------------------------------------------------------------------

def test_cli_writes_intrinsics_with_the_fit(rendered, tmp_path, monkeypatch, capfd):
    views, frames = rendered["fisheye"]
    out = tmp_path / "intrinsics.json"
    code, stdout, err = _cli(monkeypatch, capfd, ["calibrate", frames, "--board", "9x6",
                                                  "--square", "10", "--model", "fisheye",
                                                  "--out", out])
    assert code == 0, err
    assert any("RMS reprojection error" in line for line in stdout)
    k, record = read_intrinsics_record(out)
    assert k == read_intrinsics(out) and k.model == "fisheye"
    assert k.fx == pytest.approx(views.intrinsics.fx, rel=REL_TOL)
    assert record["board"] == [9, 6] and record["square_mm"] == 10.0
    assert record["n_views"] == N_VIEWS and 0 < record["rms_px"] < RMS_MAX_PX
    assert not Path(record["source"]).is_absolute()
    assert out.stat().st_mode & 0o777 == 0o666 & ~_umask()      # not the temp file's 0600
    # Same inputs, same bytes.
    again = tmp_path / "again.json"
    assert _cli(monkeypatch, capfd, ["calibrate", frames, "--board", "9x6", "--square", "10",
                                     "--model", "fisheye", "--out", again])[0] == 0
    data = json.loads(again.read_text(encoding="utf-8"))
    data["calibration"]["source"] = record["source"]
    assert data == json.loads(out.read_text(encoding="utf-8"))


def _umask() -> int:
    import os

    m = os.umask(0)
    os.umask(m)
    return m


def test_cli_refuses_to_overwrite(rendered, tmp_path, monkeypatch, capfd):
    _, frames = rendered["pinhole"]
    out = tmp_path / "k.json"
    out.write_text("{}\n", encoding="utf-8")
    args = ["calibrate", frames, "--board", "9x6", "--square", "10", "--model", "pinhole",
            "--out", out]
    code, _, err = _cli(monkeypatch, capfd, args)
    assert code == 2 and len(err) == 1 and "--overwrite" in err[0] and str(out) in err[0]
    assert out.read_text(encoding="utf-8") == "{}\n"
    # Not an intrinsics JSON colonmatch wrote: --overwrite does not replace it either.
    code, _, err = _cli(monkeypatch, capfd, [*args, "--overwrite"])
    assert code == 2 and len(err) == 1 and "colonmatch wrote" in err[0] and "--out" in err[0]
    assert out.read_text(encoding="utf-8") == "{}\n"
    out.unlink()
    assert _cli(monkeypatch, capfd, args)[0] == 0
    assert _cli(monkeypatch, capfd, [*args, "--overwrite"])[0] == 0
    assert read_intrinsics(out).model == "pinhole"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".k.json")]
    # Never into the folder being read, nor onto an input, even with --overwrite.
    inside = frames / "k.json"
    code, _, err = _cli(monkeypatch, capfd, [*args[:-1], inside, "--overwrite"])
    assert code == 2 and "input folder" in err[0] and not inside.exists()
    with pytest.raises(InputError, match="is the input"):
        calibrate_to_file(out, out, board=BOARD, square_mm=SQUARE_MM, overwrite=True)


def test_folder_without_a_board_is_one_line_naming_it(tmp_path, monkeypatch, capfd):
    frames = tmp_path / "no_board"
    frames.mkdir()
    rng = np.random.default_rng(0)
    for i in range(6):
        cv2.imwrite(str(frames / f"{i}.png"), rng.integers(0, 255, (120, 160), np.uint8))
    out = tmp_path / "k.json"
    code, _, err = _cli(monkeypatch, capfd, ["calibrate", frames, "--board", "9x6",
                                             "--square", "10", "--out", out])
    assert code == 2 and len(err) == 1, err
    assert str(frames) in err[0] and "no 9x6 checkerboard found in any of the 6" in err[0]
    assert not out.exists()


def test_wrong_board_says_so(rendered, tmp_path, monkeypatch, capfd):
    _, frames = rendered["pinhole"]
    code, _, err = _cli(monkeypatch, capfd, ["calibrate", frames, "--board", "7x5",
                                             "--square", "10", "--out", tmp_path / "k.json"])
    assert code == 2 and len(err) == 1 and str(frames) in err[0]
    assert "Check --board" in err[0] and "inner corners" in err[0]


def test_too_few_views(rendered, tmp_path):
    views, _ = rendered["pinhole"]
    few = tmp_path / "few"
    few.mkdir()
    for i, img in enumerate(views.images[:3]):
        cv2.imwrite(str(few / f"{i}.png"), img)
    with pytest.raises(InputError, match="found in only 3 of 3 frame"):
        calibrate(few, board=BOARD, square_mm=SQUARE_MM)


@pytest.mark.parametrize("args, names", [
    (["--board", "9"], "--board"), (["--board", "2x6"], "--board"),
    (["--board", "9x6", "--square", "0"], "--square"),
    (["--board", "9x6", "--square", "10", "--model", "kannala"], "--model"),
    (["--square", "10"], "--board"),
])
def test_bad_options(rendered, tmp_path, monkeypatch, capfd, args, names):
    _, frames = rendered["pinhole"]
    code, _, err = _cli(monkeypatch, capfd, ["calibrate", frames, *args, "--out",
                                             tmp_path / "k.json"])
    assert code == 2 and len(err) == 1 and names in err[0], err


def test_cli_defaults_are_the_library_defaults():
    import inspect

    import typer

    from colonmatch.cli import _register, app

    _register()
    params = {p.name: p.default for p in typer.main.get_command(app).commands["calibrate"].params}
    lib = inspect.signature(calibrate_to_file).parameters
    for name in ("model", "step", "max_views", "overwrite"):
        assert params[name] == lib[name].default, name


# --- OpenCV YAML / XML -----------------------------------------------------------------------

def _write_opencv(path: Path, k: Intrinsics, **extra) -> Path:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", k.width)
    fs.write("image_height", k.height)
    for key, v in extra.items():
        fs.write(key, v)
    fs.write("camera_matrix", k.K)
    fs.write("distortion_coefficients", np.asarray(k.dist, np.float64).reshape(-1, 1))
    fs.release()
    return path


K_OPENCV = Intrinsics(1350, 1080, 769.2, 768.4, 675.3, 548.1, "opencv",
                      (-0.31, 0.11, 0.0008, -0.0004, -0.02))
K_FISHEYE = Intrinsics(1350, 1080, 420.5, 419.8, 676.0, 541.2, "fisheye",
                       (0.021, -0.004, 0.001, -0.0002))


@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".xml"])
@pytest.mark.parametrize("k", [K_OPENCV, K_FISHEYE], ids=["opencv", "fisheye"])
def test_opencv_files_read_back(tmp_path, suffix, k):
    extra = {"fisheye_model": 1} if k.model == "fisheye" else {}
    path = _write_opencv(tmp_path / f"camera{suffix}", k, avg_reprojection_error=0.21,
                         board_width=9, board_height=6, **extra)
    assert read_intrinsics(path) == k
    _, record = read_intrinsics_record(path)
    assert record == {"rms_px": 0.21, "board": [9, 6]}


def test_opencv_file_without_distortion_is_pinhole(tmp_path):
    k = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5, "pinhole", ())
    path = _write_opencv(tmp_path / "k.yaml", dataclasses.replace(k, dist=(0.0,) * 5))
    assert read_intrinsics(path) == k


def test_ros_camera_info_yaml(tmp_path):
    path = tmp_path / "camera_info.yaml"
    path.write_text(
        "image_width: 1350\nimage_height: 1080\ncamera_name: scope\n"
        "camera_matrix:\n  rows: 3\n  cols: 3\n"
        "  data: [769.2, 0, 675.3, 0, 768.4, 548.1, 0, 0, 1]\n"
        "distortion_model: plumb_bob\n"
        "distortion_coefficients:\n  rows: 1\n  cols: 5\n"
        "  data: [-0.31, 0.11, 0.0008, -0.0004, -0.02]\n", encoding="utf-8")
    assert read_intrinsics(path) == K_OPENCV
    path.write_text(path.read_text(encoding="utf-8").replace("plumb_bob", "equidistant")
                    .replace("cols: 5\n  data: [-0.31, 0.11, 0.0008, -0.0004, -0.02]",
                             "cols: 4\n  data: [0.021, -0.004, 0.001, -0.0002]")
                    .replace("769.2", "420.5").replace("768.4", "419.8")
                    .replace("675.3", "676.0").replace("548.1", "541.2"), encoding="utf-8")
    assert read_intrinsics(path) == K_FISHEYE


@pytest.mark.parametrize("drop, says", [("camera_matrix", "no camera_matrix"),
                                        ("image_height", "no image_height")])
def test_opencv_file_missing_a_field(tmp_path, drop, says):
    path = tmp_path / "k.yaml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, v in (("image_width", 640), ("image_height", 480),
                   ("camera_matrix", K_OPENCV.K), ("distortion_coefficients", np.zeros(5))):
        if key != drop:
            fs.write(key, v)
    fs.release()
    with pytest.raises(InputError, match=says) as exc:
        read_intrinsics(path)
    assert exc.value.source == str(path)


@pytest.mark.parametrize("text, says", [
    ("camera_matrix: [1, 2\n  : x:: }", "not a readable OpenCV"),
    ("", "is empty"),
    ("image_width: 640\nimage_height: 480\ncamera_matrix: [1, 0, 2, 0, 1, 3]\n", "3x3"),
    ("image_width: 640\nimage_height: 480\ncamera_matrix: [500, 3, 320, 0, 500, 240, 0, 0, 1]\n",
     "skew"),
])
def test_bad_opencv_files(tmp_path, text, says):
    path = tmp_path / "k.yml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InputError, match=says):
        read_intrinsics(path)


def test_cli_converts_an_opencv_file(tmp_path, monkeypatch, capfd):
    src = _write_opencv(tmp_path / "camera.xml", K_OPENCV, avg_reprojection_error=0.3,
                        nr_of_frames=25)
    out = tmp_path / "intrinsics.json"
    code, _, err = _cli(monkeypatch, capfd, ["calibrate", "--from-opencv", src, "--out", out])
    assert code == 0, err
    k, record = read_intrinsics_record(out)
    assert k == K_OPENCV
    assert record == {"source": "camera.xml", "rms_px": 0.3, "n_views": 25}
    code, _, err = _cli(monkeypatch, capfd, ["calibrate", "--from-opencv", src, "--out", out])
    assert code == 2 and "--overwrite" in err[0]

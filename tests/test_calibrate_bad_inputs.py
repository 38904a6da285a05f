"""Bad input to ``colonmatch calibrate``: each ends in one line naming the input, exit 2, and
the user's files as they were; or, where the input is legitimate, the right answer.

The view sets are rendered with a known camera (tests/fixtures/checkerboard.py): copies of
one view, boards that only move in their own plane, a board small in the image's centre,
all found by OpenCV and fitted to a few hundredths of a pixel by a wrong camera.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import tests.fixtures.checkerboard as cb
from colonmatch import calib
from colonmatch.calib import calibrate
from colonmatch.errors import InputError

BOARD, SQUARE_MM = (9, 6), 10.0
ROOT = Path(__file__).resolve().parents[1]


def _cli(*args, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "colonmatch", "calibrate", *map(str, args)],
                          cwd=cwd, capture_output=True, text=True, encoding="utf-8", errors="replace", timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def _refused(proc: subprocess.CompletedProcess, *names: str) -> str:
    """The one error line; it names each of ``names``."""
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    for name in names:
        assert name in lines[0], (name, lines[0])
    return lines[0]


def _left_over(folder: Path, keep: set[str]) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name not in keep)


def _pose(rx: float, ry: float, rz: float, xyz: tuple[float, float, float]) -> np.ndarray:
    """T_cam_board: the board's centre at ``xyz`` (mm), turned by rx, ry, rz degrees."""
    T = np.eye(4)
    T[:3, :3] = cb._rotation(*np.radians([rx, ry, rz]))
    centre = np.array([(BOARD[0] - 1) / 2, (BOARD[1] - 1) / 2, 0.0]) * SQUARE_MM
    T[:3, 3] = np.asarray(xyz, float) - T[:3, :3] @ centre
    return T


def _write_views(folder: Path, images) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(images):
        cv2.imwrite(str(folder / f"{i:06d}.png"), img)
    return folder


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> tuple[cb.BoardViews, Path]:
    """Eight varied views of the board by the default pinhole camera."""
    views = cb.render_checkerboard(model="pinhole", board=BOARD, square_mm=SQUARE_MM,
                                   n_views=8, seed=0, supersample=2)
    return views, _write_views(tmp_path_factory.mktemp("good") / "frames", views.images)


def _opencv_yaml(path: Path, text: str = "") -> Path:
    path.write_text("image_width: 640\nimage_height: 480\n" + (text or (
        "camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\n"
        "distortion_coefficients: [0.1, 0, 0, 0, 0]\n")), encoding="utf-8")
    return path


# --- --overwrite replaces only colonmatch's own intrinsics JSON ------------------------------

NOTES = '{"my notes": "scope 3, lens cleaned"}\n'


def test_overwrite_keeps_a_users_json_calibrating(good, tmp_path):
    _, frames = good
    notes = tmp_path / "notes.json"
    notes.write_text(NOTES, encoding="utf-8")
    proc = _cli(frames, "--board", "9x6", "--square", "10", "--out", notes, "--overwrite",
                cwd=tmp_path)
    assert "colonmatch wrote" in _refused(proc, "notes.json", "--out")
    assert notes.read_text(encoding="utf-8") == NOTES
    assert _left_over(tmp_path, {"notes.json"}) == []


@pytest.mark.parametrize("mine", [NOTES, json.dumps({"width": 640, "height": 480, "fx": 500,
                                                      "fy": 500, "cx": 320, "cy": 240})],
                         ids=["notes", "hand-written intrinsics"])
def test_overwrite_keeps_a_users_json_converting(tmp_path, mine):
    src = _opencv_yaml(tmp_path / "K.yaml")
    notes = tmp_path / "notes.json"
    notes.write_text(mine, encoding="utf-8")
    proc = _cli("--from-opencv", src, "--out", notes, "--overwrite", cwd=tmp_path)
    _refused(proc, "notes.json", "--out")
    assert notes.read_text(encoding="utf-8") == mine
    assert _left_over(tmp_path, {"notes.json", "K.yaml"}) == []


def test_overwrite_replaces_colonmatchs_own_json_but_not_a_link_or_a_fifo(tmp_path):
    src = _opencv_yaml(tmp_path / "K.yaml")
    own = tmp_path / "own.json"
    assert _cli("--from-opencv", src, "--out", own, cwd=tmp_path).returncode == 0
    assert calib.is_colonmatch_intrinsics(own)
    assert _cli("--from-opencv", src, "--out", own, "--overwrite", cwd=tmp_path).returncode == 0
    before = own.read_text(encoding="utf-8")
    (tmp_path / "link.json").symlink_to(own)
    os.mkfifo(tmp_path / "fifo.json")
    for name, says in (("link.json", "symbolic link"), ("fifo.json", "not a regular file")):
        proc = _cli("--from-opencv", src, "--out", tmp_path / name, "--overwrite", cwd=tmp_path)
        assert says in _refused(proc, name, "--out")
    assert (tmp_path / "link.json").is_symlink() and own.read_text(encoding="utf-8") == before
    assert _left_over(tmp_path, {"own.json", "K.yaml", "link.json", "fifo.json"}) == []


# --- view sets that cannot determine the camera ----------------------------------------------

def test_copies_of_one_view_are_refused(good, tmp_path):
    """Eight copies of one view fit fx 586.5 (true 521.3) at RMS 0.04 px with no check."""
    views, _ = good
    frames = _write_views(tmp_path / "same", [views.images[0]] * 8)
    out = tmp_path / "k.json"
    proc = _cli(frames, "--board", "9x6", "--square", "10", "--out", out, cwd=tmp_path)
    line = _refused(proc, "same")
    assert "8 views but only 1 distinct board pose; need at least 5, tilted by at least 20" in line
    assert not out.exists() and _left_over(tmp_path, {"same"}) == []


def test_a_held_view_counts_once():
    c = cb.board_points(BOARD, SQUARE_MM)[:, :2] * 5 + 100
    other = c @ np.array([[0.9, 0.1], [-0.1, 0.9]]) + 40
    assert calib.distinct_poses([c, c + 0.5, c[::-1], other], (640, 480)) == 2


def test_boards_parallel_to_each_other_are_refused(tmp_path):
    """Moved and turned in its own plane only: the focal length is not determined."""
    k = cb.default_camera("pinhole")
    poses = np.stack([_pose(0, 0, rz, xyz) for rz, xyz in [
        (0, (-30, -20, 200)), (20, (30, -20, 220)), (-25, (-30, 20, 180)),
        (10, (30, 20, 240)), (-10, (0, 0, 160)), (30, (0, 10, 200))]])
    views = cb.render_views(k, poses, BOARD, SQUARE_MM, supersample=2)
    frames = _write_views(tmp_path / "flat", views.images)
    with pytest.raises(InputError, match="board planes differ by at most .* need at least 20"):
        calibrate(frames, board=BOARD, square_mm=SQUARE_MM, model="pinhole")


def test_a_board_covering_little_of_the_image_is_refused(tmp_path):
    k = cb.default_camera("pinhole")
    poses = np.stack([_pose(rx, ry, rz, (0, 0, 330)) for rx, ry, rz in [
        (30, 0, 0), (-30, 0, 10), (0, 30, -10), (0, -30, 0), (25, 25, 5), (-25, -25, 0)]])
    views = cb.render_views(k, poses, BOARD, SQUARE_MM, supersample=2)
    frames = _write_views(tmp_path / "small", views.images)
    with pytest.raises(InputError, match=r"cover only \d+ % of the image.*need at least 20 %"):
        calibrate(frames, board=BOARD, square_mm=SQUARE_MM, model="opencv")


def test_standard_deviations_are_reported_and_bounded(good, tmp_path, monkeypatch):
    views, frames = good
    out = tmp_path / "k.json"
    proc = _cli(frames, "--board", "9x6", "--square", "10", "--model", "pinhole", "--out", out,
                cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "standard deviations: fx" in proc.stdout
    record = json.loads(out.read_text(encoding="utf-8"))
    std = record["calibration"]["std_px"]
    for name in ("fx", "fy", "cx", "cy"):
        assert 0 < 1.96 * std[name] < calib.MAX_REL_STD * record[name], name
        assert record[name] == pytest.approx(getattr(views.intrinsics, name), rel=0.01)
    # The same fit, held to a bound it does not meet, is refused.
    monkeypatch.setattr(calib.views, "MAX_REL_STD", 1e-4)
    with pytest.raises(InputError, match=r"the fit is uncertain: fx .* \(95 %\)"):
        calibrate(frames, board=BOARD, square_mm=SQUARE_MM, model="pinhole")


# --- options and outputs ---------------------------------------------------------------------

def _unwritable(tmp_path: Path) -> Path:
    """A folder that cannot be written: /sys for root (who ignores permission bits)."""
    if os.geteuid() == 0:
        return Path("/sys")
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    return folder


def test_out_in_a_folder_that_cannot_be_written(good, tmp_path):
    _, frames = good
    folder = _unwritable(tmp_path)
    before = sorted(p.name for p in folder.iterdir())
    for out in (folder / "k.json", folder / "new" / "k.json"):
        proc = _cli(frames, "--board", "9x6", "--square", "10", "--out", out, cwd=tmp_path)
        assert "cannot be written" in _refused(proc, str(out))
    assert sorted(p.name for p in folder.iterdir()) == before


@pytest.mark.parametrize("board", ["99999999999999999999x6", "1" + "0" * 5000 + "x6", "1001x6"])
def test_huge_board(good, tmp_path, board):
    _, frames = good
    proc = _cli(frames, "--board", board, "--square", "10", "--out", tmp_path / "k.json",
                cwd=tmp_path)
    _refused(proc, "--board")
    assert _left_over(tmp_path, set()) == []


@pytest.mark.parametrize("square", ["0", "-1", "nan", "inf", "1e308", "1e-300"])
def test_bad_square(good, tmp_path, square):
    _, frames = good
    proc = _cli(frames, "--board", "9x6", "--square", square, "--out", tmp_path / "k.json",
                cwd=tmp_path)
    _refused(proc, "--square")
    assert _left_over(tmp_path, set()) == []


def test_out_name_too_long_for_the_file_system(good, tmp_path):
    _, frames = good
    out = tmp_path / ("a" * 260 + ".json")
    proc = _cli(frames, "--board", "9x6", "--square", "10", "--out", out, cwd=tmp_path)
    _refused(proc)
    assert _left_over(tmp_path, set()) == []


# --- bad sources -----------------------------------------------------------------------------

def test_a_video_of_one_frame(good, tmp_path):
    from colonmatch.io.video import h264_writer

    views, _ = good
    writer = h264_writer(tmp_path / "one.mp4", (640, 480), 10.0, threads=1)
    writer.send(np.ascontiguousarray(np.repeat(views.images[0][..., None], 3, -1)))
    writer.close()
    proc = _cli("one.mp4", "--board", "9x6", "--square", "10", "--out", "k.json", cwd=tmp_path)
    assert "found in only 1 of 1 frame(s), every one" in _refused(proc, "one.mp4")
    assert _left_over(tmp_path, {"one.mp4"}) == []


def _folder(tmp_path: Path, good, kind: str) -> tuple[Path, str]:
    """A frames folder with one bad image, and the name the error must give."""
    views, _ = good
    folder = _write_views(tmp_path / kind, views.images[:6])
    if kind == "sizes":
        cv2.imwrite(str(folder / "000009.png"), cv2.resize(views.images[6], (320, 240)))
        return folder, "000009.png"
    if kind == "corrupt":
        data = (folder / "000005.png").read_bytes()
        (folder / "000005.png").write_bytes(data[:300])
        return folder, "000005.png"
    for f in folder.iterdir():                               # "tiny": 1x1 images
        cv2.imwrite(str(f), np.zeros((1, 1), np.uint8))
    return folder, "tiny"


@pytest.mark.parametrize("kind", ["sizes", "corrupt", "tiny"])
def test_bad_images(good, tmp_path, kind):
    folder, names = _folder(tmp_path, good, kind)
    proc = _cli(folder, "--board", "9x6", "--square", "10", "--out", "k.json", cwd=tmp_path)
    _refused(proc, names)
    assert _left_over(tmp_path, {kind}) == []


@pytest.mark.parametrize("text, says", [
    ("camera_matrix:\n  rows: 2\n  cols: 2\n  data: [500, 0, 0, 500]\n", "3x3"),
    ("camera_matrix: [-500, 0, 320, 0, 500, 240, 0, 0, 1]\n", "fx -500"),
    ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\n"
     "distortion_coefficients: [.nan, 0, 0, 0, 0]\n", "finite"),
    ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_model: equidistant\n"
     "distortion_coefficients: [0.1, 0, 0, 0, 0]\n", "fisheye model takes 4"),
], ids=["2x2", "negative-fx", "nan-dist", "fisheye-5"])
def test_bad_opencv_files(tmp_path, text, says):
    src = _opencv_yaml(tmp_path / "K.yaml", text)
    proc = _cli("--from-opencv", src, "--out", tmp_path / "k.json", cwd=tmp_path)
    assert says in _refused(proc, "K.yaml")
    assert _left_over(tmp_path, {"K.yaml"}) == []


def test_a_16_bit_rgba_board_is_a_board(good, tmp_path):
    """Legitimate: 16-bit colour with alpha calibrates as the 8-bit gray images do."""
    views, frames = good
    deep = tmp_path / "deep"
    deep.mkdir()
    for f in sorted(frames.iterdir()):
        img = cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2BGRA).astype(np.uint16) * 257
        cv2.imwrite(str(deep / f.name), img)
    res = calibrate(deep, board=BOARD, square_mm=SQUARE_MM, model="pinhole")
    ref = calibrate(frames, board=BOARD, square_mm=SQUARE_MM, model="pinhole")
    assert res.intrinsics.fx == pytest.approx(ref.intrinsics.fx, rel=1e-6)
    assert res.intrinsics.fx == pytest.approx(views.intrinsics.fx, rel=0.01)

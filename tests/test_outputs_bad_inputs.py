"""Bad outputs and frames: one line naming the input, exit 2, nothing left behind.

Outputs that cannot be written (a read-only folder, /proc, /sys, a full file system), names
the file system cannot hold or OpenCV cannot take, symbolic link loops, an implausible crop
radius, a markups label with an id beyond any integer type, and frames a careless user or a
hostile file would give. Tests run as root here, where permission bits stop nothing: a
read-only folder is a read-only tmpfs when one can be mounted, else (not root) chmod.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from colonmatch.errors import InputError
from colonmatch.io.atomic import atomic_dir, atomic_path, check_output, resumable_dir

ROOT = Path(__file__).resolve().parents[1]
LINUX = sys.platform.startswith("linux")


def _cli(*args, cwd: Path, timeout: float = 120) -> tuple[int, list[str]]:
    """Exit status and the non-empty stderr lines of ``colonmatch ARGS`` (args may be bytes)."""
    proc = subprocess.run([sys.executable, "-m", "colonmatch", *(os.fsdecode(a) for a in args)],
                          cwd=cwd, capture_output=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    err = proc.stderr.decode("utf-8", "backslashreplace")
    return proc.returncode, [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip()]


@pytest.fixture
def cli(monkeypatch, capsys):
    """``colonmatch ARGS`` in this process, through ``main`` (its error handling), run in
    ``cwd``: its exit status and non-empty stderr lines. Quicker than a subprocess: for the
    cases that could not end the process."""
    from colonmatch.cli import main

    def run(*args, cwd: Path) -> tuple[int, list[str]]:
        monkeypatch.chdir(cwd)
        monkeypatch.setattr(sys, "argv", ["colonmatch", *(os.fsdecode(a) for a in args)])
        capsys.readouterr()
        with pytest.raises(SystemExit) as exit_:
            main()
        return exit_.value.code, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]

    return run


def _one_line(code: int, err: list[str], *says: str) -> None:
    assert code == 2, (code, err)
    assert not any("Traceback" in ln for ln in err), err
    assert len(err) == 1 and err[0].startswith("error: "), err
    for s in says:
        assert s in err[0], err


def _png(path, h=32, w=64, seed=0) -> np.ndarray:
    img = (np.random.default_rng(seed).random((h, w, 3)) * 200 + 20).astype(np.uint8)
    Path(os.fsdecode(path)).write_bytes(cv2.imencode(".png", img)[1].tobytes())
    return img


def _intrinsics(path: Path, w=64, h=32) -> Path:
    path.write_text(json.dumps({"fx": 50.0, "fy": 50.0, "cx": w / 2, "cy": h / 2,
                                "width": w, "height": h}))
    return path


def _names(folder: Path) -> list[str]:
    return sorted(os.listdir(folder))


@pytest.fixture
def readonly_dir(tmp_path):
    """A folder nobody can write in: a read-only tmpfs (root), else a folder chmod 0o500."""
    folder = tmp_path / "ro"
    folder.mkdir()
    if os.geteuid() != 0:
        folder.chmod(0o500)
        yield folder
        folder.chmod(0o700)
        return
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(folder)],
                             capture_output=True).returncode == 0
    if not mounted:
        pytest.skip("cannot mount a read-only tmpfs here")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], capture_output=True)


# --- Frames whose names are not UTF-8: read correctly, or one line, never a crash ---------

def test_frames_named_in_bytes_are_read_as_they_are(tmp_path):
    from colonmatch.io.intrinsics import read_intrinsics
    from colonmatch.io.video import iter_raw_frames
    from colonmatch.recon.frames import FrameSettings, read_mask_image

    folder = os.path.join(os.fsencode(tmp_path), b"fr\xffames")
    os.mkdir(folder)
    truth = [_png(os.path.join(folder, b"\xff\xfe%d.png" % i), seed=i) for i in range(3)]
    got = [f.image for f in iter_raw_frames(os.fsdecode(folder))]
    assert len(got) == 3 and all(np.array_equal(a, b) for a, b in zip(got, truth, strict=True))
    # A mask image too (white = valid): the same reader.
    mask = os.path.join(folder, b"m\xff.png")
    Path(os.fsdecode(mask)).write_bytes(cv2.imencode(".png", np.full((32, 64), 255, np.uint8))[1])
    k = read_intrinsics(_intrinsics(tmp_path / "K.json"))
    assert not read_mask_image(os.fsdecode(mask), k, FrameSettings()).any()


def test_reconstruct_on_frames_named_in_bytes_is_no_crash(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        _png(os.path.join(os.fsencode(folder), b"\xff\xfe%d.png" % i), seed=i)
    # Intrinsics of another size: the first frame is read, then refused (before: exit 139).
    code, err = _cli("reconstruct", folder, "--intrinsics", _intrinsics(tmp_path / "K.json", 128, 64),
                     "--out", tmp_path / "rec", cwd=tmp_path)
    _one_line(code, err, "frames are 64×32 but the intrinsics are for 128×64")
    assert _names(tmp_path) == ["K.json", "frames"]


def test_a_video_named_in_bytes_is_one_line(tmp_path):
    video = os.path.join(os.fsencode(tmp_path), b"\xff\xfev.mp4")
    Path(os.fsdecode(video)).write_bytes(b"not a video either")
    code, err = _cli("reconstruct", video, "--intrinsics", _intrinsics(tmp_path / "K.json"),
                     "--out", tmp_path / "rec", cwd=tmp_path)
    _one_line(code, err, "not valid UTF-8", "rename the file")
    assert len(_names(tmp_path)) == 2


# --- An --out that cannot be written: checked before the work, in one place ---------------

@pytest.mark.skipif(not LINUX, reason="/proc and /sys are Linux's")
@pytest.mark.parametrize("command", ["phantom", "crop", "score", "ctc"])
def test_an_out_nobody_can_write_is_one_line(cli, tmp_path, command):
    (tmp_path / "rec").mkdir()
    (tmp_path / "ct.nii.gz").write_bytes(b"")
    out = "/proc/colonmatch-out" if command == "ctc" else "/sys/colonmatch-out"
    args = {"phantom": ["phantom", out, "--size", "64x32", "--frames", "2"],
            "crop": ["crop", "rec", "--out", out, "--overwrite"],
            "score": ["score", "rec/cloud.ply", "rec", "--out", out],
            "ctc": ["ctc", "ct.nii.gz", "--out", out]}[command]
    t0 = time.monotonic()
    code, err = cli(*args, cwd=tmp_path)
    _one_line(code, err, out, "not writable", "--out")
    assert time.monotonic() - t0 < 60          # refused before any work
    assert _names(tmp_path) == ["ct.nii.gz", "rec"]


@pytest.mark.parametrize("where", ["readonly", "proc", "sys"])
def test_every_writer_refuses_an_unwritable_folder(tmp_path, request, where):
    if where != "readonly" and not LINUX:
        pytest.skip("/proc and /sys are Linux's")
    base = {"proc": Path("/proc"), "sys": Path("/sys")}.get(where)
    base = request.getfixturevalue("readonly_dir") if base is None else base
    for out in (base / "colonmatch-out", base / "new" / "colonmatch-out"):
        with pytest.raises(InputError, match="not writable") as exc:
            check_output(out, overwrite=True)
        assert exc.value.source == str(out)
        with pytest.raises(InputError, match="not writable"):
            resumable_dir(out)
        for cm in (atomic_dir(out, overwrite=True), atomic_path(out)):
            with pytest.raises(InputError, match="not writable"), cm:
                pytest.fail("the body ran")
    if where == "readonly":
        assert os.listdir(base) == []


# --- Names: any name the file system takes works; a longer one is one line ---------------

def test_a_250_character_out_is_written(tmp_path):
    from colonmatch.io.atomic import temp_glob

    out = tmp_path / ("r" * 250)
    with atomic_dir(out, command="test") as tmp:
        assert len(tmp.name) <= 255
        assert list(tmp_path.glob(temp_glob(out))) == [tmp]     # a killed batch worker's, found
        (tmp / "a.txt").write_text("done")
    assert (out / "a.txt").read_text() == "done"
    with atomic_path(tmp_path / ("f" * 245 + ".json")) as tmp:
        tmp.write_text("{}")
    assert sorted(p.name[:3] for p in tmp_path.iterdir()) == ["fff", "rrr"]


def test_an_out_name_too_long_for_the_file_system_is_one_line(cli, tmp_path):
    (tmp_path / "rec").mkdir()
    out = tmp_path / ("r" * 300)
    code, err = cli("crop", "rec", "--out", out, cwd=tmp_path)
    _one_line(code, err, str(out), "300 bytes, longer than the file system allows")
    with pytest.raises(InputError, match="longer than the file system allows"):
        check_output(tmp_path / "/".join(["d" * 200] * 25))           # a path past 4096 bytes
    assert _names(tmp_path) == ["rec"]


@pytest.mark.parametrize("command", ["reconstruct", "crop"])
def test_an_input_name_too_long_for_the_file_system_is_one_line(cli, tmp_path, command):
    long = "i" * 300
    _intrinsics(tmp_path / "K.json")
    args = {"reconstruct": ["reconstruct", long, "--intrinsics", "K.json", "--out", "rec"],
            "crop": ["crop", long, "--out", "crop"]}[command]
    code, err = cli(*args, cwd=tmp_path)
    _one_line(code, err, long, "longer than the file system allows")
    assert _names(tmp_path) == ["K.json"]


def test_an_out_with_a_nul_byte_or_not_utf8_is_one_line(cli, tmp_path):
    with pytest.raises(InputError, match="NUL byte"):
        check_output(tmp_path / "a\0b")
    with pytest.raises(InputError, match="NUL byte"):
        with atomic_path(tmp_path / "a\0b.json"):
            pass
    (tmp_path / "rec").mkdir()
    code, err = cli("crop", "rec", "--out", os.fsencode(tmp_path) + b"/out\xff", cwd=tmp_path)
    _one_line(code, err, "is not valid UTF-8", "--out")
    assert _names(tmp_path) == ["rec"]


# --- Symbolic link loops ------------------------------------------------------------------

def test_a_frames_folder_that_is_a_symlink_loop_is_one_line(cli, tmp_path):
    (tmp_path / "loop").symlink_to("loop")
    code, err = cli("reconstruct", "loop", "--intrinsics", _intrinsics(tmp_path / "K.json"),
                     "--out", "rec", cwd=tmp_path)
    _one_line(code, err, "loop:", "loop of symbolic links")
    assert _names(tmp_path) == ["K.json", "loop"]


def test_an_out_through_a_symlink_loop_is_refused(tmp_path):
    (tmp_path / "loop").symlink_to("loop")
    with pytest.raises(InputError, match="loop of symbolic links"):
        check_output(tmp_path / "loop" / "out")
    with pytest.raises(InputError, match="symbolic link"):
        check_output(tmp_path / "loop")
    assert _names(tmp_path) == ["loop"]


# --- crop --radius: finite and plausible --------------------------------------------------

@pytest.mark.parametrize("radius", ["1e308", "1e6"])
def test_an_implausible_crop_radius_is_one_line(cli, tmp_path, radius):
    import open3d as o3d

    from colonmatch.io.trajectory import write_tum
    from colonmatch.transforms import look_at

    rec = tmp_path / "rec"
    rec.mkdir()
    rng = np.random.default_rng(0)
    theta, z = rng.uniform(-np.pi, np.pi, 3000), rng.uniform(-30, 30, 3000)
    o3d.io.write_point_cloud(str(rec / "cloud.ply"), o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(np.c_[10 * np.cos(theta), 10 * np.sin(theta), z])))
    a = np.linspace(0, 2 * np.pi, 9, endpoint=False)
    T = np.stack([look_at(np.array([0.0, 2 * np.cos(t), 2 * np.sin(t)]), np.array([10.0, 0, 0]),
                          np.array([0.0, 0.0, 1.0])) for t in a])
    write_tum(rec / "poses.txt", np.arange(9, dtype=float), T)
    code, err = cli("crop", "rec", "--out", "crop", "--radius", radius, cwd=tmp_path)
    _one_line(code, err, "--radius", "not a plausible crop radius", "at most 10 x the cloud's extent")
    assert _names(tmp_path) == ["rec"]


# --- Markups ------------------------------------------------------------------------------

def _markups(path: Path, points: list[tuple[str, list[float]]]) -> Path:
    from colonmatch.io.markups import write_markups

    write_markups(path, [p[0] for p in points], [p[1] for p in points],
                  descriptions=["8 mm"] * len(points))
    return path


def test_a_markups_label_with_a_huge_id_names_the_file_and_the_label(tmp_path):
    from colonmatch.ctc.annotations import read_annotations

    path = _markups(tmp_path / "p.mrk.json", [("P99999999999999999999999", [1.0, 2.0, 3.0])])
    with pytest.raises(InputError, match="P99999999999999999999999.*too large") as exc:
        read_annotations(path)
    assert exc.value.source == str(path)
    ok = read_annotations(_markups(tmp_path / "q.mrk.json", [("P2147483647", [1.0, 2.0, 3.0])]))
    assert ok.polyps[0].polyp_id == 2**31 - 1


def _markups_doc(points: list) -> dict:
    from colonmatch.io.markups import SCHEMA

    return {"@schema": SCHEMA, "markups": [{"type": "Fiducial", "controlPoints": points}]}


def test_markups_with_100000_points_are_read(tmp_path):
    from colonmatch.io.markups import read_markup_points

    n = 100_000
    path = tmp_path / "many.mrk.json"
    path.write_text(json.dumps(_markups_doc([{"label": f"F-{k}", "position": [k, 0.0, 1.0]}
                                              for k in range(n)])))
    t0 = time.monotonic()
    points = read_markup_points(path)
    assert len(points) == n and points[-1].position_lps_mm[0] == n - 1
    assert time.monotonic() - t0 < 30


@pytest.mark.parametrize("text, says", [
    ('{"label": "P1", "position": [1' + "0" * 400 + ', 0, 0]}', "three finite numbers"),
    ('{"label": "P1", "position": [1' + "0" * 5000 + ', 0, 0]}', "not valid JSON"),
    ('{"label": "P1", "position": ' + "[" * 100_000 + "1" + "]" * 100_000 + "}", "nested too deep"),
], ids=["int-beyond-float", "int-of-5000-digits", "nested-100000-deep"])
def test_hostile_markups_numbers_name_the_file(tmp_path, text, says):
    from colonmatch.io.markups import read_markup_points

    path = tmp_path / "h.mrk.json"
    path.write_text(json.dumps(_markups_doc([])).replace('"controlPoints": []',
                                                          f'"controlPoints": [{text}]'))
    with pytest.raises(InputError, match=says) as exc:
        read_markup_points(path)
    assert exc.value.source == str(path)


# --- More bad frames and outputs, as a careless user or a hostile file gives them --------

def _frames_error(source, k_path, **range_) -> InputError:
    from colonmatch.io.intrinsics import read_intrinsics
    from colonmatch.recon.frames import FrameSettings, load_frames

    with pytest.raises(InputError) as exc:
        load_frames(str(source), read_intrinsics(k_path), settings=FrameSettings(**range_))
    return exc.value


def _bomb(path: Path, w: int, h: int) -> None:
    """A PNG whose header claims w × h pixels (a decompression bomb's header)."""
    import struct
    import zlib

    b = bytearray(cv2.imencode(".png", np.zeros((32, 64, 3), np.uint8))[1].tobytes())
    b[16:24] = struct.pack(">II", w, h)
    b[29:33] = struct.pack(">I", zlib.crc32(bytes(b[12:29])))
    path.write_bytes(bytes(b))


def test_bad_frames_name_the_file_and_the_problem(tmp_path):
    from colonmatch.io.video import h264_writer

    k = _intrinsics(tmp_path / "K.json")
    (tmp_path / "empty.mp4").write_bytes(b"")
    (tmp_path / "text.mp4").write_text("an extension that lies")
    one, mixed, fake, loopy, bomb = (tmp_path / n for n in ("one", "mixed", "fake", "loopy", "bomb"))
    for d in (one, mixed, fake, loopy, bomb):
        d.mkdir()
    _png(one / "0.png")
    _png(mixed / "0.png"), _png(mixed / "1.png", h=16)
    (fake / "0.png").write_text("not a PNG")
    (loopy / "0.png").symlink_to("0.png")
    _bomb(bomb / "0.png", 60000, 60000)
    w = h264_writer(tmp_path / "v.mp4", (64, 32), 10.0)
    for i in range(4):
        w.send(np.random.default_rng(i).integers(20, 220, (32, 64, 3), dtype=np.uint8))
    w.close()
    cases = [("empty.mp4", {}, "no frames could be decoded"),
             ("text.mp4", {}, "no frames could be decoded"),
             ("one", {}, "needs at least 2 frames for a reconstruction, got 1"),
             ("mixed", {}, "the frames must share one size and type"),
             ("fake", {}, "cannot be read as an image"),
             ("loopy", {}, "cannot be read as an image"),
             ("bomb", {}, "cannot be read as an image"),
             ("v.mp4", {"start": 100.0}, "got 0 in the selection"),
             ("v.mp4", {"start": 50}, "got 0 in the selection")]
    for name, range_, says in cases:
        exc = _frames_error(tmp_path / name, k, **range_)
        assert says in exc.problem and name in exc.source, (name, exc)


def test_a_decompression_bomb_frame_is_one_line(cli, tmp_path):
    (tmp_path / "bomb").mkdir()
    for i in range(2):
        _bomb(tmp_path / "bomb" / f"{i}.png", 60000, 60000)
    code, err = cli("reconstruct", "bomb", "--intrinsics", _intrinsics(tmp_path / "K.json"),
                     "--out", "rec", cwd=tmp_path)
    _one_line(code, err, "bomb/0.png", "cannot be read as an image")
    assert _names(tmp_path) == ["K.json", "bomb"]


def test_an_out_that_is_a_file_or_a_folder_of_the_wrong_kind(cli, tmp_path):
    (tmp_path / "rec").mkdir()
    (tmp_path / "notes.txt").write_text("mine")
    code, err = cli("crop", "rec", "--out", "notes.txt", "--overwrite", cwd=tmp_path)
    _one_line(code, err, "notes.txt", "exists and is not a folder")
    with pytest.raises(InputError, match="is a folder"):
        with atomic_path(tmp_path / "rec"):
            pass
    from colonmatch.io.atomic import check_output_file

    with pytest.raises(InputError, match="is a folder"):
        check_output_file(tmp_path / "rec")
    with pytest.raises(InputError, match="is the input"):
        check_output_file(tmp_path / "notes.txt", inputs=[tmp_path / "notes.txt"])
    assert (tmp_path / "notes.txt").read_text() == "mine" and _names(tmp_path) == ["notes.txt", "rec"]


def test_a_full_file_system_is_one_line_and_leaves_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(InputError, match="file system is full"):
        with atomic_dir(out) as tmp:
            (tmp / "half.txt").write_text("half")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    with pytest.raises(InputError, match="file system is full"):
        with atomic_path(tmp_path / "x.json"):
            raise OSError(errno.EDQUOT, os.strerror(errno.EDQUOT))
    assert _names(tmp_path) == []
    if os.geteuid() != 0 or not LINUX:
        return
    small = tmp_path / "small"
    small.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(small)],
                      capture_output=True).returncode:
        return
    try:        # a real one: 16 kB, a 1 MB file
        with pytest.raises(InputError, match="file system is full"):
            with atomic_dir(small / "out") as tmp:
                (tmp / "big.bin").write_bytes(b"\0" * 2**20)
        assert os.listdir(small) == []
    finally:
        subprocess.run(["umount", str(small)], capture_output=True)


def test_a_phantom_frame_beyond_8k_is_one_line(cli, tmp_path):
    code, err = cli("phantom", "case", "--size", "100000x100000", "--frames", "2", cwd=tmp_path)
    _one_line(code, err, "--size", "at most 8192 pixels")
    assert _names(tmp_path) == []

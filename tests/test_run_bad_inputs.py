"""Bad pose, case, COLMAP and batch inputs: each ends in one line naming the input, exit 2.

The command-line cases run at once, as subprocesses (`colonmatch` as a user runs it), in one
module fixture; the rest call the library. Inputs are the smallest that reach each check: a
case folder's CT and video are never read by these cases, so they are empty files.
"""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest

from colonmatch.errors import InputError
from colonmatch.io.colmap import check_model_camera, frames_of_images
from colonmatch.io.intrinsics import Intrinsics
from colonmatch.io.poses import PoseSource, poses_for_frames, read_T_sensor_cam
from colonmatch.io.trajectory import read_tum

W, H = 96, 64
K = {"width": W, "height": H, "fx": 60.0, "fy": 60.0, "cx": W / 2 - 0.5, "cy": H / 2 - 0.5}


def _tum(path: Path, n: int = 4, step: float = 5.0) -> Path:
    """n poses, ``step`` apart along x (a colonoscope's few mm per frame, in mm)."""
    path.write_text("".join(f"{i * 0.04:.2f} {i * step} 0 0 0 0 0 1\n" for i in range(n)),
                    encoding="utf-8")
    return path


def _hand_eye(path: Path, tz: str) -> Path:
    path.write_text(f"1 0 0 0\n0 1 0 0\n0 0 1 {tz}\n0 0 0 1\n", encoding="utf-8")
    return path


def _frames(folder: Path, n: int = 4) -> Path:
    """n textured frames, each 2 px along from the last."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur((rng.random((H, W + 2 * n)) * 255).astype(np.uint8), (3, 3), 0)
    for i in range(n):
        cv2.imwrite(str(folder / f"f{i}.png"), tex[:, 2 * i:2 * i + W])
    return folder


def _colmap(folder: Path, camera: str, n: int = 4, names: str = "f{}.png") -> Path:
    """A text model of n images translating along x, with the camera line ``camera``."""
    folder.mkdir(parents=True)
    (folder / "cameras.txt").write_text(f"1 {camera}\n", encoding="utf-8")
    (folder / "images.txt").write_text(
        "".join(f"{i + 1} 1 0 0 0 {-0.1 * i} 0 0 1 {names.format(i)}\n\n" for i in range(n)),
        encoding="utf-8")
    return folder


def _case(folder: Path, *extra: str) -> Path:
    """A case folder whose CT and video are empty (read after every check here)."""
    folder.mkdir(parents=True)
    for name in ("ct.nii.gz", "video.mp4", *extra):
        (folder / name).write_bytes(b"")
    (folder / "intrinsics.json").write_text(json.dumps(K), encoding="utf-8")
    return folder


# name → (argv with {in} for the inputs folder and {out} for the output, the input the one
# error line must name, a word the line must hold).
CLI_CASES = {
    "start_frame_negative": (["reconstruct", "{in}/frames", "--intrinsics", "{in}/k.json",
                              "--start-frame", "-3"], "--start-frame", ">= 0"),
    "end_frame_before_start": (["reconstruct", "{in}/frames", "--intrinsics", "{in}/k.json",
                                "--start-frame", "8", "--end-frame", "2"], "--end-frame",
                               "--start-frame"),
    "rescore_unknown": (["batch", "{in}/case", "--rescore", "foo"], "--rescore", "foo"),
    "tum_format_on_colmap": (["reconstruct", "{in}/frames", "--intrinsics", "{in}/k.json",
                              "--poses", "{in}/model", "--poses-format", "tum"], "{in}/model",
                             "--poses-format colmap"),
    "hand_eye_1e300": (["run", "{in}/case", "--poses", "{in}/T.txt", "--T-sensor-cam",
                        "{in}/he_huge.txt"], "{in}/he_huge.txt", "100 mm"),
    "mm_trajectory_read_as_m": (["run", "{in}/case", "--poses", "{in}/T.txt", "--poses-units",
                                 "m"], "{in}/T.txt", "--poses-units mm"),
}


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    """Every CLI case run once, four at a time: name → (completed process, inputs, out)."""
    inp = tmp_path_factory.mktemp("inputs")
    _frames(inp / "frames")
    (inp / "k.json").write_text(json.dumps(K), encoding="utf-8")
    _colmap(inp / "model", f"PINHOLE {W} {H} 60 60 {W / 2} {H / 2}")
    _tum(inp / "T.txt")
    _hand_eye(inp / "he_huge.txt", "1e300")
    _case(inp / "case")

    def run(name):
        argv, _, _ = CLI_CASES[name]
        out = tmp_path_factory.mktemp(name) / "out"
        args = [a.replace("{in}", str(inp)).replace("{out}", str(out)) for a in argv]
        if "--out" not in args:
            args += ["--out", str(out)]
        proc = subprocess.run([sys.executable, "-m", "colonmatch", *args], capture_output=True,
                              text=True, encoding="utf-8", errors="replace", timeout=300, cwd=inp)
        return name, (proc, inp, out)

    with ThreadPoolExecutor(4) as pool:
        return dict(pool.map(run, CLI_CASES))


@pytest.mark.parametrize("name", sorted(CLI_CASES))
def test_cli_case_names_the_input(cli_runs, name):
    proc, inp, out = cli_runs[name]
    _, source, word = CLI_CASES[name]
    source = source.replace("{in}", str(inp))
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"error: {source}: "), lines[0]
    assert word in lines[0], lines[0]
    assert not out.exists() and not any(out.parent.iterdir()), list(out.parent.iterdir())


def _reconstruct_refuses(tmp_path, *, match: str, source, **kw) -> None:
    """``reconstruct`` of 4 small frames refuses with ``match`` naming ``source``, and
    writes nothing."""
    from colonmatch.recon import reconstruct

    frames = _frames(tmp_path / "in" / "frames")
    (tmp_path / "out_parent").mkdir()
    with pytest.raises(InputError, match=match) as err:
        reconstruct(frames, Intrinsics(**K), tmp_path / "out_parent" / "out", progress=False,
                    **kw)
    assert err.value.source == str(source)
    assert not any((tmp_path / "out_parent").iterdir())


def test_an_all_black_mask(tmp_path):
    cv2.imwrite(str(tmp_path / "black.png"), np.zeros((H, W), np.uint8))
    _reconstruct_refuses(tmp_path, match=r"leaves 0\.0 % of the frame valid.*inverted",
                         source=tmp_path / "black.png", mask=tmp_path / "black.png")


def test_a_colmap_camera_of_another_image_size(tmp_path):
    model = _colmap(tmp_path / "model", f"PINHOLE {2 * W} {2 * H} 120 120 {W} {H}")
    _reconstruct_refuses(tmp_path, match=rf"\({2 * W}x{2 * H}, .*the intrinsics given "
                         rf"\({W}x{H}, .*image size differs", source=model, poses=model)


# ----- trajectories -----

@pytest.mark.parametrize("rows, problem", [
    (["0 0 0 0 0 0 0 1", "1 1 0 0 0 0 0 1", "1 2 0 0 0 0 0 1"], r"line 3: timestamp 1 is not after"),
    (["0 0 0 0 0 0 0 1", "2 1 0 0 0 0 0 1", "1 2 0 0 0 0 0 1"], r"line 3: timestamp 1 is not after"),
    (["0 0 0 0 0 0 0 0"], r"line 1: quaternion .* length 0"),
    (["0 0 nan 0 0 0 0 1"], r"line 1: holds NaN"),
])
def test_a_broken_tum_file_is_named_with_its_line(tmp_path, rows, problem):
    (tmp_path / "t.txt").write_text("\n".join(rows) + "\n", encoding="utf-8")
    with pytest.raises(InputError, match=problem) as err:
        read_tum(tmp_path / "t.txt")
    assert err.value.source == str(tmp_path / "t.txt")


def test_a_folder_given_as_a_tum_file(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(InputError, match="is a folder, not a TUM trajectory file") as err:
        poses_for_frames(PoseSource(tmp_path / "d", format="tum"), None, n_frames=4)
    assert err.value.source == str(tmp_path / "d")


def test_poses_out_of_scale_for_a_colonoscope(tmp_path):
    # mm read as m: 15 m of travel.
    with pytest.raises(InputError, match=r"span 15 m.*--poses-units mm"):
        poses_for_frames(PoseSource(_tum(tmp_path / "t.txt"), units="m"), None, n_frames=4)
    # As mm the same file is a colonoscope's 15 mm, and read.
    fp = poses_for_frames(PoseSource(tmp_path / "t.txt"), None, n_frames=4)
    assert fp.T_world_cam[-1, 0, 3] == 15.0


def test_a_mm_trajectory_read_as_m_by_reconstruct(tmp_path):
    traj = _tum(tmp_path / "t.txt")
    _reconstruct_refuses(tmp_path, match=r"span 15 m.*--poses-units mm", source=traj,
                         poses=PoseSource(traj, units="m"))


def test_a_metre_trajectory_read_as_mm_is_refused_by_its_depth(tmp_path, monkeypatch):
    """Poses in m read as mm span 15 µm, so the scene lies within 0.1 mm of the camera;
    the depth range is faked (no texture to triangulate here), its check is the pipeline's."""
    import colonmatch.recon.pipeline as pipeline

    monkeypatch.setattr(pipeline, "estimate_depth_range", lambda *a, **k: (0.016, 0.087))
    traj = _tum(tmp_path / "t.txt", step=0.005)
    _reconstruct_refuses(tmp_path, match=r"0\.0\d+ mm to 0\.1\d+ mm from the camera.*"
                         r"--poses-units m\)", source=traj, poses=traj)


@pytest.mark.parametrize("tz, problem", [("150", "150 mm long"), ("nan", "NaN")])
def test_a_hand_eye_transform_no_scope_has(tmp_path, tz, problem):
    with pytest.raises(InputError, match=problem) as err:
        read_T_sensor_cam(_hand_eye(tmp_path / "he.txt", tz))
    assert err.value.source == str(tmp_path / "he.txt")
    T = np.eye(4)
    T[2, 3] = 1e300
    with pytest.raises(InputError, match="1e\\+300 mm long") as err:
        PoseSource("em.txt", T_sensor_cam=T)
    assert err.value.source == "T_sensor_cam"


# ----- COLMAP -----

def test_a_tum_file_given_as_a_colmap_model(tmp_path):
    traj = _tum(tmp_path / "t.txt")
    with pytest.raises(InputError, match="is a file, not a COLMAP model folder.*--poses-format "
                       "tum") as err:
        poses_for_frames(PoseSource(traj, format="colmap"), None, n_frames=4)
    assert err.value.source == str(traj)


def test_colmap_images_of_frames_the_video_has_not():
    with pytest.raises(InputError, match=r"numbers 0-7 do not fit the 6 frames \(0-5\)"):
        frames_of_images([f"f{i}.png" for i in range(8)], 6, source="images.txt")


def test_a_colmap_camera_of_another_focal_length_is_refused():
    k = Intrinsics(**K)
    with pytest.raises(InputError, match=r"k\.json.*focal length \(100 % apart\)") as err:
        check_model_camera(Intrinsics(**{**K, "fx": 120.0, "fy": 120.0}), k, source="model",
                           intrinsics="k.json")
    assert err.value.source == "model"
    # COLMAP's refinement of the focal length, a few per cent, is the same camera.
    check_model_camera(Intrinsics(**{**K, "fx": 63.0, "fy": 58.0}), k, source="model",
                       intrinsics="k.json")


# ----- case folders -----

@pytest.mark.parametrize("extra, names", [
    (("intrinsics.yaml",), "intrinsics.json and intrinsics.yaml"),
    (("intrinsics.yml", "intrinsics.xml"), "intrinsics.json and intrinsics.yml and intrinsics.xml"),
])
def test_a_case_with_two_intrinsics_files(tmp_path, extra, names):
    from colonmatch.run import run_case

    case = _case(tmp_path / "c", *extra)
    with pytest.raises(InputError, match=f"holds {names}: keep one intrinsics file") as err:
        run_case(case, tmp_path / "out")
    assert err.value.source == str(case)
    assert not (tmp_path / "out").exists()


def test_a_truth_json_that_is_a_list(tmp_path):
    from colonmatch.ctc.annotations import read_annotations

    (tmp_path / "truth.json").write_text("[1, 2]", encoding="utf-8")
    with pytest.raises(InputError, match="no 'polyps' list") as err:
        read_annotations(tmp_path / "truth.json")
    assert err.value.source == str(tmp_path / "truth.json")


@pytest.mark.parametrize("setting, option", [
    ({"poses_units": "m"}, "--poses-units"),
    ({"T_sensor_cam": tuple(tuple(r) for r in np.eye(4).tolist())}, "--T-sensor-cam"),
    ({"poses_time_offset_s": 0.5}, "--poses-time-offset"),
])
def test_trajectory_options_while_tracking(tmp_path, setting, option):
    from colonmatch.run import RunSettings, run_case

    case = _case(tmp_path / "c")
    with pytest.raises(InputError, match="this run tracks the camera") as err:
        run_case(case, tmp_path / "out", settings=RunSettings(poses="track", **setting))
    assert err.value.source == option
    assert not (tmp_path / "out").exists()


# ----- batch -----

def test_a_batch_of_no_case_or_a_case_twice(tmp_path):
    from colonmatch.run.batch import run_batch

    case = _case(tmp_path / "a" / "c")
    other = _case(tmp_path / "b" / "c")
    with pytest.raises(InputError, match="no case folders") as err:
        run_batch([], tmp_path / "out")
    assert err.value.source == "cases"
    with pytest.raises(InputError, match="given twice") as err:
        run_batch([case, tmp_path / "a" / ".." / "a" / "c"], tmp_path / "out")
    with pytest.raises(InputError, match=f"shares its name with the case folder {case}") as err:
        run_batch([case, other], tmp_path / "out")
    assert err.value.source == str(other)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command, file", [("ctc", "ctc.json"), ("run", "run.json")])
def test_a_batch_into_another_commands_folder(tmp_path, command, file):
    from colonmatch.run.batch import run_batch

    case = _case(tmp_path / "c")
    theirs = {".colonmatch": f"colonmatch {command}\n", file: "{}"}
    (tmp_path / "r").mkdir()
    for name, text in theirs.items():
        (tmp_path / "r" / name).write_text(text, encoding="utf-8")
    with pytest.raises(InputError, match=f"`colonmatch {command}` wrote, not a batch folder"
                       ) as err:
        run_batch([case], tmp_path / "r")
    assert err.value.source == str(tmp_path / "r")
    assert {p.name: p.read_text() for p in (tmp_path / "r").iterdir()} == theirs


def test_a_batch_goes_on_in_its_own_folder(tmp_path):
    from colonmatch.io.atomic import resumable_dir

    # A batch folder goes on; so does one an older colonmatch marked without a command.
    for marker in ("colonmatch batch\n", "colonmatch\n"):
        (tmp_path / "b").mkdir(exist_ok=True)
        (tmp_path / "b" / ".colonmatch").write_text(marker, encoding="utf-8")
        (tmp_path / "b" / "results.csv").write_text("", encoding="utf-8")
        assert resumable_dir(tmp_path / "b", command="batch") == tmp_path / "b"

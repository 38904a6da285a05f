"""Case and result folders (colonmatch/run/folders.py): where the inputs are, and what may be
read. The viewer's own tests (test_viewer_security.py) check the same rules through it."""

from __future__ import annotations

from pathlib import Path

import pytest

from colonmatch.errors import InputError
from colonmatch.run.folders import CaseFolder, Readable, ResultFolder
from colonmatch.run.record import RunInputs, RunRecord, write_run_record
from colonmatch.run.settings import RunSettings
from tests.fixtures.synthetic.result_dir import make_result_dir


def _case(folder: Path, *names: str) -> Path:
    """A case folder with empty input files (only their names are looked at here)."""
    (folder / "frames").mkdir(parents=True)
    for name in ("ct.nii.gz", "intrinsics.json", *names):
        (folder / name).write_bytes(b"")
    return folder


def _record(result: Path, case: str, **inputs) -> None:
    write_run_record(result, RunRecord(case=case, inputs=RunInputs(**inputs), metric=True,
                                       settings=RunSettings(), timings_s={}))


def test_case_folder_finds_its_inputs_and_the_poses_a_run_asks_for(tmp_path):
    case = CaseFolder.find(_case(tmp_path / "case", "truth.json", "trajectory_gt.txt"))
    assert (case.ct.name, case.frames.name, case.intrinsics.name) == ("ct.nii.gz", "frames",
                                                                      "intrinsics.json")
    assert case.annotations == case.truth == tmp_path / "case" / "truth.json"
    assert case.pose_file("auto") is None and case.pose_file("track") is None
    assert case.pose_file("gt") == tmp_path / "case" / "trajectory_gt.txt"
    with pytest.raises(InputError, match="neither a pose mode"):
        case.pose_file("nowhere.txt")
    with pytest.raises(InputError, match="case folder not found"):
        CaseFolder.find(tmp_path / "missing")
    (_case(tmp_path / "bare") / "intrinsics.json").unlink()
    with pytest.raises(InputError, match="no intrinsics"):
        CaseFolder.find(tmp_path / "bare")


def test_result_folder_from_itself_or_its_score_folder_and_its_readable_case(tmp_path):
    result = make_result_dir(tmp_path / "result", n_patches=8, n_theta=16, n_len=10,
                             n_frames=2, frames=False).root
    case = _case(tmp_path / "case", "video.mp4")
    for given in (result, result / "score"):
        f = ResultFolder.open(given)
        assert (f.root, f.ctc, f.score, f.recon, f.crop) == (
            result, result / "ctc", result / "score", result / "recon", None)
        assert f.run is None and f.case is None and f.readable.roots == (result.resolve(),)
    _record(result, "../case", frames="video.mp4", intrinsics="intrinsics.json")
    f = ResultFolder.open(result)
    assert f.case == case.resolve() and f.notes == ()
    assert f.readable.allows(case / "video.mp4") and not f.readable.allows(tmp_path)
    assert f.case_input("intrinsics") == f.case / "intrinsics.json"
    assert f.frame_sources() == (f.case / "video.mp4", f.case / "frames")
    assert f.truth_files() == (result / "truth.json", f.case / "truth.json")
    assert f.input_path("case", case_dir=tmp_path / "moved") == (tmp_path / "moved").resolve()
    # A recorded case that is no case folder opens nothing.
    _record(result, "/")
    f = ResultFolder.open(result)
    assert f.case is None and f.readable.roots == (result.resolve(),)
    assert "is not a case folder" in f.notes[0]


def test_not_a_result_folder_is_named(tmp_path):
    with pytest.raises(InputError, match="result folder not found"):
        ResultFolder.open(tmp_path / "none")
    with pytest.raises(InputError, match="no scores.csv here and no score/ folder"):
        ResultFolder.open(tmp_path)
    (tmp_path / "score").mkdir()
    with pytest.raises(InputError, match="no ctc/ folder"):
        ResultFolder.open(tmp_path)


def test_readable_follows_symlinks_out(tmp_path):
    (tmp_path / "inside").mkdir()
    (tmp_path / "outside.txt").write_text("x")
    (tmp_path / "inside" / "link.txt").symlink_to(tmp_path / "outside.txt")
    r = Readable(((tmp_path / "inside").resolve(),))
    assert not r.allows(tmp_path / "inside" / "link.txt")
    assert not r.allows(tmp_path / "inside" / ".." / "outside.txt")
    notes: list[str] = []
    assert not r.optional(tmp_path / "inside" / "link.txt", notes, "not shown")
    assert "outside the result folder: not read (not shown)" in notes[0]
    with pytest.raises(InputError, match="outside the result folder"):
        r.required(tmp_path / "inside" / "link.txt")

"""Outputs name no input by its absolute path (which in hospitals often holds a patient's
name) unless asked with --record-paths; batch exit codes.

Fast: the path rule, the records' resolution, the batch's failures and argument checks. Slow
(a small phantom, stored under a folder named like a patient): `run` and `batch` end to end,
every output file grepped.
"""

from __future__ import annotations

import csv
import shutil
import sys
import time
from pathlib import Path

import pytest

from colonmatch.io.paths import recorded_path, resolve_recorded
from colonmatch.run.record import RunInputs, RunRecord
from colonmatch.run.settings import RunSettings

PATIENT = "Doe^Jane_19700101"


def _leaks(folder: Path, *needles: str) -> list[str]:
    """``file: needle`` for every file under ``folder`` (bytes, text or binary) that holds one."""
    found = []
    for f in sorted(folder.rglob("*")):
        if f.is_file():
            data = f.read_bytes()
            found += [f"{f.relative_to(folder)}: {n}" for n in needles if n.encode() in data]
    return found


def _needles(tmp_path: Path) -> tuple[str, ...]:
    return "Doe^Jane", "Jane", str(tmp_path), str(tmp_path.resolve())


# ----- the rule (colonmatch.io.paths) -----

@pytest.mark.parametrize("path, folder, expected", [
    ("study/case", "study/result", "../case"),           # the demo: case beside its result
    ("study/case", "study/case/result", ".."),           # the result inside the case
    ("study/case/ct.nii.gz", "study/case", "ct.nii.gz"),  # an input inside the folder
    ("study/case/frames", "study/case", "frames"),
    ("study/result", "study/result", "."),               # the folder itself (the viewer line)
    ("study/case", "study/b/cases/case__gt", "../../../case"),
    (f"{PATIENT}/case", "results/run", "case"),          # elsewhere: its name alone, not
    (f"{PATIENT}/case/video.mp4", "results/run/recon", "video.mp4"),   # ../../Doe^Jane/case
])
def test_recorded_path_names_no_folder_but_the_input(tmp_path, path, folder, expected):
    got = recorded_path(tmp_path / path, tmp_path / folder)
    assert got == expected
    if expected not in ("case", "video.mp4"):        # found again where it was written
        assert resolve_recorded(got, tmp_path / folder) == (tmp_path / path).resolve()


def test_recorded_path_is_absolute_only_when_asked(tmp_path):
    case = tmp_path / PATIENT / "case"
    got = recorded_path(case, tmp_path / "results" / "run", absolute=True)
    assert got == str(case.resolve())
    assert resolve_recorded(got, tmp_path / "elsewhere") == case.resolve()


def test_run_record_resolves_its_paths(tmp_path):
    res, case = tmp_path / "study" / "result", tmp_path / "study" / "case"
    rec = RunRecord(case="../case", inputs=RunInputs(truth="truth.json"), metric=True,
                    settings=RunSettings(), timings_s={})
    assert rec.path("case", res) == case.resolve()
    assert rec.path("truth", res) == (case / "truth.json").resolve()
    assert rec.path("poses", res) is None
    moved = tmp_path / "moved"            # a batch knows where its case folders are now
    assert rec.path("truth", res, case_dir=moved) == (moved / "truth.json").resolve()
    assert rec.path("ct", res) is None
    with pytest.raises(KeyError, match="valid: case, ct, frames"):
        rec.path("video", res)
    old = RunRecord(case=str(case.resolve()),
                    inputs=RunInputs(truth=str((case / "truth.json").resolve())),
                    metric=True, settings=RunSettings(), timings_s={})      # an older record: absolute
    assert old.path("truth", tmp_path / "anywhere") == (case / "truth.json").resolve()


def test_recon_record_resolves_its_paths(tmp_path):
    from colonmatch.io.intrinsics import Intrinsics
    from colonmatch.recon.record import ReconRecord

    rec = ReconRecord(source="../frames", poses="../traj.txt",
                      intrinsics=Intrinsics(64, 48, 50.0, 50.0, 31.5, 23.5), depth_range=(1, 2),
                      reference_frames=(0,), n_points=1, voxel_size=0.1, settings={},
                      timings_s={})
    assert rec.path("source", tmp_path / "rec") == (tmp_path / "frames").resolve()
    assert rec.path("poses", tmp_path / "rec") == (tmp_path / "traj.txt").resolve()
    import dataclasses

    assert dataclasses.replace(rec, poses="tracked").path("poses", tmp_path) is None


# ----- batch: exit codes, failures without tracebacks or paths -----

def _main(monkeypatch, *args: str) -> int:
    from colonmatch.cli import main

    monkeypatch.setattr(sys, "argv", ["colonmatch", *args])
    with pytest.raises(SystemExit) as exc:
        main()
    return exc.value.code


@pytest.fixture
def no_cluster(monkeypatch):
    """Dask's LocalCluster and Client replaced by stand-ins that record being called."""
    import dask.distributed

    started = []

    def stand_in(*a, **kw):
        started.append((a, kw))
        raise AssertionError("a Dask cluster was started")

    monkeypatch.setattr(dask.distributed, "LocalCluster", stand_in)
    monkeypatch.setattr(dask.distributed, "Client", stand_in)
    return started


@pytest.mark.parametrize("bad, message", [
    (["--method", "nope"], "unknown method 'nope'"),
    (["--rescore", "nope"], "unknown method 'nope'"),
    (["--poses", "sideways"], "unknown pose mode 'sideways'"),
])
def test_batch_bad_names_exit_2_before_any_cluster(tmp_path, monkeypatch, capsys, no_cluster,
                                                   bad, message):
    case = tmp_path / PATIENT / "case"
    case.mkdir(parents=True)
    t = time.perf_counter()
    code = _main(monkeypatch, "batch", str(case), "--out", str(tmp_path / "b"), *bad)
    assert time.perf_counter() - t < 5
    assert code == 2 and not no_cluster
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "valid:" in err
    assert not (tmp_path / "b").exists()


def _broken_cases(root: Path) -> list[Path]:
    """Two cases that fail at once: no video; no ground-truth poses for ``--poses gt``."""
    no_video, no_poses = root / "no_video", root / "no_poses"
    for c in (no_video, no_poses):
        c.mkdir(parents=True)
        (c / "ct.nii.gz").write_bytes(b"not a CT")
        (c / "intrinsics.json").write_text("{")
    (no_poses / "video.mp4").write_bytes(b"not a video")
    return [no_video, no_poses]


def test_batch_exits_1_naming_each_failed_case(tmp_path, monkeypatch, capsys):
    import dask.distributed

    cluster = dask.distributed.LocalCluster       # threads in this process: starts in a second
    monkeypatch.setattr(dask.distributed, "LocalCluster",
                        lambda host, **kw: cluster(**{**kw, "processes": False}))
    cases = _broken_cases(tmp_path / PATIENT)
    out = tmp_path / "batch"
    code = _main(monkeypatch, "batch", *map(str, cases), "--out", str(out), "--method", "cpd",
                 "--poses", "gt")
    assert code == 1
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
    assert sorted(ln.split()[1] for ln in err) == ["no_poses", "no_video"]
    assert any("no video.mp4" in ln for ln in err) and all("Traceback" not in ln for ln in err)
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert sorted(r["case"] for r in rows) == ["no_poses", "no_video"]
    assert all(r["status"].startswith("input error: ") and "\n" not in r["status"] for r in rows)
    log = (out / "batch.log").read_text()
    assert log.count("Traceback (most recent call last)") == 2 and "no_poses (poses gt): input error: no_poses: --poses gt" in log
    assert "Traceback" not in (out / "results.csv").read_text()
    assert _leaks(out, *_needles(tmp_path)) == []
    assert all(ln.startswith("error: ") and PATIENT not in ln for ln in err)


@pytest.mark.parametrize("command", ["run", "demo", "batch", "reconstruct"])
def test_record_paths_option_reaches_the_library(command, monkeypatch):
    from typer.testing import CliRunner

    from colonmatch.cli import _register, app

    _register()
    target, args = {
        "run": ("colonmatch.run.run_case", ["run", "case", "--out", "o"]),
        "demo": ("colonmatch.run.demo.run_demo", ["demo"]),
        "batch": ("colonmatch.run.batch.run_batch", ["batch", "case", "--out", "o"]),
        "reconstruct": ("colonmatch.recon.reconstruct",
                        ["reconstruct", "f", "--intrinsics", "k.json", "--out", "o"]),
    }[command]
    seen = []

    def stand_in(*a, **kw):
        seen.append(kw.get("record_paths"))
        raise _Called

    monkeypatch.setattr(target, stand_in)
    for extra in ([], ["--record-paths"]):
        assert isinstance(CliRunner().invoke(app, args + extra).exception, _Called)
    assert seen == [False, True]


class _Called(Exception):
    """Raised by a stand-in for the library function once it has seen its arguments."""


# ----- end to end on a phantom stored under a patient's name -----

@pytest.fixture(scope="module")
def patient_case(tmp_path_factory):
    """A small `paper` phantom (coarse CT, 12 frames) in ``.../Doe^Jane_19700101/case``."""
    from colonmatch.phantom import make_phantom

    case = tmp_path_factory.mktemp("privacy") / PATIENT / "case"
    make_phantom(case, seed=0, preset="paper", width=320, height=90, n_frames=12,
                 spacing_mm=(1.4, 1.4, 2.0), progress=False)
    return case


def _settings():
    from colonmatch.ctc import CTCSettings
    from colonmatch.registration.settings import ScoreSettings
    from colonmatch.run import RunSettings

    return RunSettings(poses="gt", methods=("cpd",), ctc=CTCSettings(n_patches=20),
                       score=ScoreSettings(progress=False))


@pytest.mark.slow
def test_run_outputs_name_no_patient_path(patient_case, tmp_path):
    from colonmatch.errors import InputError
    from colonmatch.recon.record import load_recon_record
    from colonmatch.run import run_case
    from colonmatch.run.record import load_paper_figures, load_run_record
    from colonmatch.run.rescore import rescore_result

    root = patient_case.parent.parent
    needles = _needles(root)
    # Elsewhere: every input by name, the case only by its folder's name.
    res = tmp_path / "results" / "run"
    run_case(patient_case, res, settings=_settings(), echo=lambda *_: None)
    assert _leaks(res, *needles) == []
    rec = load_run_record(res)
    assert rec.case == "case" and rec.inputs.truth == "truth.json"
    assert rec.settings.poses == "gt"
    assert load_recon_record(res / "recon").source == "video.mp4"
    assert "Case: `case`" in (res / "report.md").read_text()
    assert "colonmatch view ." in (res / "report.md").read_text()
    figures = load_paper_figures(res)
    assert figures[0].correct_patch is not None
    # Rescore needs the truth: not found from here, it says so; told where, it goes on.
    with pytest.raises(InputError, match="not found from here"):
        rescore_result(res, ("cpd",))
    assert rescore_result(res, ("cpd",), case_dir=patient_case) == ["cpd"]
    assert load_paper_figures(res)[0].correct_patch == figures[0].correct_patch
    assert _leaks(res, *needles) == []

    # Beside the case: ../case, found again by the record alone.
    beside = patient_case.parent / "result"
    run_case(patient_case, beside, settings=_settings(), echo=lambda *_: None)
    assert _leaks(beside, *needles) == []
    rec = load_run_record(beside)
    assert rec.case == "../case" and rec.path("case", beside) == patient_case.resolve()
    assert rec.path("truth", beside).is_file() and rec.path("frames", beside).is_file()

    # Asked for: absolute paths, which the record and rescore find from anywhere.
    absolute = tmp_path / "results" / "absolute"
    run_case(patient_case, absolute, settings=_settings(), record_paths=True, echo=lambda *_: None)
    text = (absolute / "run.json").read_text()
    assert str(patient_case.resolve()) in text
    assert str(patient_case.resolve()) in load_recon_record(absolute / "recon").source
    moved = tmp_path / "moved"
    shutil.move(absolute, moved)
    rec = load_run_record(moved)
    assert rec.path("case", moved) == patient_case.resolve()
    assert rescore_result(moved, ("cpd",)) == ["cpd"]


@pytest.mark.slow
def test_batch_with_a_broken_case_exits_1(patient_case, tmp_path, monkeypatch, capsys):
    broken = patient_case.parent / "broken"
    shutil.copytree(patient_case, broken)
    (broken / "intrinsics.json").write_text('{"width": "wide"}')
    out = tmp_path / "batch"
    code = _main(monkeypatch, "batch", str(patient_case), str(broken), "--out", str(out),
                 "--method", "cpd", "--poses", "gt")
    assert code == 1
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and err[0].startswith("error: broken (poses gt): input error: ")
    assert "intrinsics.json" in err[0] and PATIENT not in err[0]
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert {r["case"]: r["status"] for r in rows if r["case"] == "case"} == {"case": "ok"}
    bad = [r for r in rows if r["case"] == "broken"]
    assert len(bad) == 1 and "Traceback" not in bad[0]["status"]
    assert "Traceback (most recent call last)" in (out / "batch.log").read_text()
    assert _leaks(out, *_needles(patient_case.parent.parent)) == []

"""A result reruns from its own record: ``colonmatch run CASE --config OLD/run.json`` (and
``score --config OLD/score/summary.json``) give the same bytes as the first run.

The first run has settings no default gives (20 patches, one method, a scoring seed), so a
rerun that ignored --config would write another table; the record must load back into exactly
those settings.
"""

from __future__ import annotations

import sys

import pytest

from colonmatch.ctc import CTCSettings
from colonmatch.registration.settings import ScoreSettings
from colonmatch.run import RunSettings, load_run_record, run_case

SETTINGS = RunSettings(poses="gt", methods=("cpd",), ctc=CTCSettings(n_patches=20, seed=2),
                       score=ScoreSettings(seed=3, progress=False))
SAME = ("score/scores.csv", "recon/poses.txt", "recon/cloud.ply", "crop/cloud.ply")


def _main(monkeypatch, *args: str) -> int:
    from colonmatch.cli import main

    monkeypatch.setattr(sys, "argv", ["colonmatch", *map(str, args)])
    with pytest.raises(SystemExit) as exc:
        main()
    return exc.value.code


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    """A small `paper` phantom (coarse CT, 12 frames) and its result with SETTINGS."""
    from colonmatch.phantom import make_phantom

    root = tmp_path_factory.mktemp("rerun")
    make_phantom(root / "case", seed=0, preset="paper", width=320, height=90, n_frames=12,
                 spacing_mm=(1.4, 1.4, 2.0), progress=False)
    run_case(root / "case", root / "a", settings=SETTINGS, echo=lambda *_: None)
    return root


def test_the_record_loads_back_the_settings_it_ran_with(first_run):
    record = load_run_record(first_run / "a")
    assert record.settings == SETTINGS            # not the defaults: --config must matter
    assert record.settings != RunSettings()
    assert load_run_record(first_run / "a" / "run.json") == record


def test_run_with_config_gives_the_same_bytes(first_run, monkeypatch):
    root = first_run
    code = _main(monkeypatch, "run", root / "case", "--out", root / "b", "--config",
                 root / "a" / "run.json", "--workers", "1")
    assert code == 0
    for name in SAME:
        assert (root / "b" / name).read_bytes() == (root / "a" / name).read_bytes(), name
    rows = (root / "b" / "score" / "scores.csv").read_text("utf-8").splitlines()
    assert len(rows) == 1 + 20                    # 20 patches, cpd alone: the recorded run
    # The same settings recorded again, but for the threads (--workers: no result changes).
    assert load_run_record(root / "b").settings.with_workers(None) == SETTINGS


def test_score_with_config_gives_the_same_table(first_run, monkeypatch):
    root = first_run
    code = _main(monkeypatch, "score", root / "a" / "crop" / "cloud.ply", root / "a" / "ctc",
                 "--cameras", root / "a" / "recon" / "poses.txt", "--out", root / "s",
                 "--config", root / "a" / "score" / "summary.json")
    assert code == 0
    assert (root / "s" / "scores.csv").read_bytes() == (root / "a" / "score" / "scores.csv").read_bytes()


@pytest.mark.parametrize("command, option", [
    (["run", "case", "--out", "o", "--method", "icp-point"], "--method"),
    (["run", "case", "--out", "o", "--poses", "auto"], "--poses"),    # the default, but given
    (["run", "case", "--out", "o", "--step", "2"], "--step"),
    (["score", "cloud.ply", "ctc", "--out", "o", "--seed", "1"], "--seed"),
    (["score", "cloud.ply", "ctc", "--out", "o", "--metric"], "--metric"),
])
def test_an_option_that_changes_a_setting_is_refused_with_config(command, option, tmp_path,
                                                                 monkeypatch, capsys):
    code = _main(monkeypatch, *command, "--config", tmp_path / "run.json")
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {option}: ") and "--config" in err
    assert not (tmp_path / "o").exists()


def test_rescore_uses_the_recorded_settings(first_run, tmp_path):
    """Rescored with what run.json records (scoring seed 3, scale fixed), cpd's rows come
    back the same bytes; the defaults (seed 0) would not give them."""
    import shutil

    from colonmatch.run.rescore import rescore_result

    res = tmp_path / "a"
    shutil.copytree(first_run / "a", res)
    assert rescore_result(res, ("cpd",), case_dir=first_run / "case") == ["cpd"]
    assert (res / "score" / "scores.csv").read_bytes() == (
        first_run / "a" / "score" / "scores.csv").read_bytes()
    assert rescore_result(res, ("cpd",), case_dir=first_run / "case") == []     # current
    assert "cpd" in load_run_record(res).rescored

"""The whole pipeline on a small phantom: run, report, batch (resumable) — marked slow."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from colonmatch.errors import InputError


@pytest.fixture(scope="module")
def e2e_case(tmp_path_factory):
    from colonmatch.phantom import make_phantom

    out = tmp_path_factory.mktemp("e2e") / "paper_e2e"
    make_phantom(out, seed=0, preset="paper", width=1280, height=360, n_frames=32, progress=False)
    return out


@pytest.mark.slow
def test_run_and_batch_on_a_small_paper_phantom(e2e_case, tmp_path):
    from colonmatch.run.batch import run_batch

    methods = ("matcher", "cpd")
    r1 = run_batch([e2e_case], tmp_path / "batch", poses=("gt",), methods=methods, progress=False)
    assert (r1.n_done, r1.n_skipped, r1.n_failed) == (1, 0, 0)
    res = tmp_path / "batch" / "cases" / "paper_e2e__gt"
    for f in ("report.md", "report.html", "run.json", "score/scores.csv", "score/summary.json",
              "ctc/patches.npz", "recon/cloud.ply", "crop/cloud.ply", "crop/crop.json",
              "figures/fig5_reconstruction.png"):
        assert (res / f).is_file(), f
    rows = list(csv.DictReader(open(r1.table)))
    assert [r["method"] for r in rows] == list(methods) and all(r["status"] == "ok" for r in rows)
    from colonmatch.run.record import load_paper_figures
    from colonmatch.scoring import load_score_dir, target_polyp

    # The 15 mm polyp (id 2) is the sweep's target: as in the README's demo, both methods put
    # it first of all 370 patches, and the 8 mm polyp's σ is well above it.
    assert target_polyp(e2e_case / "truth.json") == 2
    figs = {f.method: f for f in load_paper_figures(res)}
    for f in figs.values():
        assert f.correct_rank == 1 and f.best_label == "polyp", f
        assert f.ratio_other_polyp > 1.2, f
    # Given poses are metric: no method changed the scale of any patch's transform.
    for m in load_score_dir(res / "score").methods:
        assert np.allclose(np.cbrt(np.linalg.det(m.T_ct_oc[:, :3, :3])), 1.0, atol=1e-9), m.name
    # Resumed: nothing redone, the table is the same.
    before = open(r1.table).read()
    r2 = run_batch([e2e_case], tmp_path / "batch", poses=("gt",), methods=methods, progress=False)
    assert (r2.n_done, r2.n_skipped) == (0, 1)
    assert open(r2.table).read() == before
    # Rescored in place: the reconstruction is kept, cpd comes back the same (deterministic)
    # beside the matcher's untouched rows, and a second rescore finds nothing to redo.
    from colonmatch.run.rescore import rescore_result

    cloud_mtime = (res / "recon" / "cloud.ply").stat().st_mtime_ns
    r3 = run_batch([e2e_case], tmp_path / "batch", poses=("gt",), methods=methods,
                   progress=False, rescore=("cpd",))
    assert r3.n_failed == 0
    assert rescore_result(res, ("cpd",)) == []

    def no_time(text):
        return [{k: v for k, v in r.items() if k != "time_s"} for r in csv.DictReader(text)]
    assert no_time(open(r3.table)) == no_time(before.splitlines())
    assert (res / "recon" / "cloud.ply").stat().st_mtime_ns == cloud_mtime
    from colonmatch.run.record import load_run_record

    assert "cpd" in load_run_record(res).rescored
    scores = list(csv.DictReader(open(res / "score" / "scores.csv")))
    assert sorted({r["method"] for r in scores}) == ["cpd", "matcher"] and len(scores) == 2 * 370


def test_run_case_rejects_a_folder_without_ct(tmp_path):
    from colonmatch.run import run_case

    (tmp_path / "case").mkdir()
    with pytest.raises(InputError, match="no CT"):
        run_case(tmp_path / "case", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_batch_rejects_missing_case(tmp_path):
    from colonmatch.run.batch import run_batch

    with pytest.raises(InputError, match="case folder not found"):
        run_batch([tmp_path / "nope"], tmp_path / "b")


@pytest.mark.slow
def test_demo_prints_the_ranking_and_names_only_final_paths(tmp_path):
    """`colonmatch demo` end to end on a small video: the README's ranking (the 15 mm polyp
    first for the paper's cpd and the default matcher), the Table 1 ratio, and no output
    naming a temporary folder."""
    from typer.testing import CliRunner

    from colonmatch.cli import app
    from colonmatch.cli import run as _  # noqa: F401  (registers demo)

    out = tmp_path / "demo"
    res = CliRunner().invoke(app, ["demo", "--out", str(out), "--size", "1280x360", "--frames", "32"])
    assert res.exit_code == 0, res.output
    rows = {line.split()[0]: line.split() for line in res.output.splitlines()
            if line.split() and line.split()[0] in ("matcher", "cpd")}
    # method, answer (words), best patch, label, correct rank, sigma correct, wrong/correct
    for method in ("matcher", "cpd"):
        assert rows[method][-4] == "polyp" and rows[method][-3] == "1", res.output
        assert " ".join(rows[method][1:3]) == "polyp 2", res.output    # the answer: 15 mm
    assert float(rows["cpd"][-1]) > 1.5
    assert (out / "result" / "report.md").is_file()
    for f in out.rglob("*"):
        if f.suffix in (".json", ".md", ".html", ".csv"):
            assert ".part" not in f.read_text(), f

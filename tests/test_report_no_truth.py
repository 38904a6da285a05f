"""The run report without ground truth: the answer, its confidence, the margin and the rival,
no empty truth columns; with truth the paper's yardsticks plus the confidence; the paper's
own figures only for a `paper` phantom."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from colonmatch.io.ply import read_ply
from colonmatch.io.trajectory import read_tum
from colonmatch.run.report import case_preset, write_report
from colonmatch.scoring import load_score_dir, paper_figures, summarise_table
from tests.fixtures.synthetic.result_dir import make_result_dir

PAPER_SENTENCE = "The paper (rigid CPD, printed phantom)"


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    """The synthetic result: cpd's σ lowest at polyp 1 (0.5, polyp 2 at 3.9×; the others
    2-4), icp-point's lowest at the last patch, a wall patch (1.0 + 0.02 · (P-1-i))."""
    res = make_result_dir(tmp_path_factory.mktemp("report") / "res", frames=False)
    table = load_score_dir(res.root / "score")
    return res, table


def _report(res, table, out, *, target, preset=None, diameters=None):
    out.mkdir()
    write_report(out, table=table, figures=paper_figures(table, target),
                 cloud_world=read_ply(res.root / "recon" / "cloud.ply").points,
                 T_world_cam=read_tum(res.root / "recon" / "poses.txt")[1],
                 timings={"score": 1.0}, view_dir=".", case_name="case",
                 diameters={1: 15.0, 2: 8.0} if diameters is None else diameters,
                 preset=preset)
    return (out / "report.md").read_text(encoding="utf-8"), \
        (out / "report.html").read_text(encoding="utf-8")


def _answer_rows(md: str) -> tuple[list[str], dict[str, list[str]]]:
    block = md.split("## Which CTC structure is the OC view?", 1)[1].split("\n\n", 2)[1]
    rows = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in block.splitlines()
            if ln.startswith("|") and not ln.startswith("|---")]
    return rows[0], {r[0]: r for r in rows[1:]}


def test_without_truth_the_report_gives_answer_confidence_margin_and_rival(result, tmp_path):
    res, table = result
    md, page = _report(res, table, tmp_path / "r", target=None)
    for text in (md, page):
        assert "None" not in text and "–" not in text and "nan" not in text.lower()
    header, rows = _answer_rows(md)
    assert header == ["method", "answer", "confidence", "best patch", "σ best (mm)", "runner-up",
                      "σ runner-up / σ best", "time (s)"]
    assert not any("correct" in h for h in header)
    assert "normalised" not in md and "correct polyp's rank" not in md
    # cpd: polyp 1 (patch 13, σ 0.5) beats every fold and wall patch; the rival answer's best
    # patch is the lowest σ outside polyp 1's patch, its margin σ_rival / 0.5.
    cpd, k1 = table["cpd"], res.polyp_patches[1]
    others = np.flatnonzero(table.polyp_ids != 1)
    rival = int(others[np.argmin(cpd.sigma[others])])
    row = rows["cpd"]
    assert row[1] == "15 mm polyp (id 1)"
    assert row[3] == f"patch {k1}, 15 mm polyp (id 1)" and row[4] == "0.5"
    assert row[5].startswith(f"patch {rival}, ")
    assert float(row[6]) == pytest.approx(cpd.sigma[rival] / 0.5, abs=0.006)
    # The calibrated confidence of the verdict (cpd is calibrated), printed as in summary.json.
    conf = summarise_table(table)["cpd"].verdict.confidence
    assert conf is not None and row[2] == f"{conf:.2f}"
    # icp-point: its best patch is the last one, a wall patch: no reported polyp in view,
    # the rival the best polyp patch; the method is not calibrated, and says so.
    icp = rows["icp-point"]
    last = len(table.labels) - 1
    assert icp[1] == "no reported polyp in view" and icp[2] == "not calibrated"
    assert icp[3] == f"patch {last}, {table.labels[last]}"
    best_polyp = max(res.polyp_patches.values())    # icp-point's σ falls with the index
    assert icp[5] == f"patch {best_polyp}, 8 mm polyp (id 2)"
    # Table 1 keeps σ per polyp, without the columns normalised by the unknown correct one.
    assert "| σ 15 mm polyp (id 1) | σ 8 mm polyp (id 2) |" in md
    # Not a paper phantom: the paper's own figures are not quoted.
    assert PAPER_SENTENCE not in md


def test_with_truth_the_paper_columns_stay_and_confidence_is_added(result, tmp_path):
    res, table = result
    md, _ = _report(res, table, tmp_path / "r", target=1, preset="paper")
    header, rows = _answer_rows(md)
    assert header[:3] == ["method", "answer", "confidence"]
    assert "correct polyp's rank" in header and "σ at correct (mm)" in header
    row = dict(zip(header, rows["cpd"], strict=True))
    assert row["correct polyp's rank"] == "1" and row["σ at correct (mm)"] == "0.5"
    assert row["σ at nearest wrong polyp / σ at correct"] == "3.90"
    assert row["confidence"] == f"{summarise_table(table)['cpd'].verdict.confidence:.2f}"
    assert "None" not in md and "–" not in md
    assert "normalised 15 mm polyp (id 1)" in md
    assert PAPER_SENTENCE in md


def test_the_paper_sentence_follows_the_preset_only(result, tmp_path):
    res, table = result
    assert PAPER_SENTENCE in _report(res, table, tmp_path / "a", target=None, preset="paper")[0]
    assert PAPER_SENTENCE not in _report(res, table, tmp_path / "b", target=1,
                                         preset="random")[0]


def test_a_ct_without_annotated_polyps_has_no_polyp_table(result, tmp_path):
    import dataclasses

    res, table = result
    bare = dataclasses.replace(table, polyp_ids=np.full(len(table.polyp_ids), -1, np.int64))
    md, page = _report(res, bare, tmp_path / "r", target=None, diameters={})
    assert "None" not in md and "–" not in md and "None" not in page
    _, rows = _answer_rows(md)
    # No polyp to name: the answer abstains and its runner-up is simply the second-best patch.
    cpd = bare["cpd"]
    second = int(np.argsort(cpd.sigma, kind="stable")[1])
    assert rows["cpd"][1] == "no reported polyp in view"
    assert rows["cpd"][5] == f"patch {second}, {bare.labels[second]}"
    assert "## Table 1 of the paper" not in md and "No polyp is reported" in md


def test_case_preset_reads_truth_json(tmp_path):
    truth = tmp_path / "truth.json"
    assert case_preset(None) is None and case_preset(truth) is None
    truth.write_text(json.dumps({"preset": "paper", "polyps": []}), encoding="utf-8")
    assert case_preset(truth) == "paper"
    truth.write_text("not json", encoding="utf-8")
    assert case_preset(truth) is None


def test_html_table_has_no_empty_cells(result, tmp_path):
    res, table = result
    _, page = _report(res, table, tmp_path / "r", target=None)
    assert not re.search(r"<t[dh]>\s*</t[dh]>", page)

"""Reviews and batches without a browser: review.json (atomic, history, corrupt file kept),
the Review panel, a batch folder of two cases loaded and stepped through."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from colonmatch.errors import InputError
from tests.fixtures.synthetic.result_dir import make_result_dir

# Two cases that differ (patch counts), so the case shown can be told apart.
CASES = {"c0": 30, "c1": 36}


def make_batch(root: Path, *, failed: str | None = "c2") -> Path:
    """A batch folder as `colonmatch batch --poses gt` lays it out: cases/CASE__gt/ result
    folders and results.csv with each method's verdict (from the folder's summary.json), and
    one failed case."""
    from colonmatch.run.batch import TABLE_FIELDS
    from colonmatch.scoring.store import load_summary

    rows = []
    for seed, (name, n) in enumerate(CASES.items()):
        res = make_result_dir(root / "cases" / f"{name}__gt", n_patches=n, seed=seed)
        for m, s in load_summary(res.root / "score").items():
            v = s.verdict
            rows.append({"case": name, "poses": "gt", "method": m, "best_patch": v.patch_id,
                         "answer_polyp": "" if v.polyp_id is None else v.polyp_id,
                         "log_ratio": v.log_ratio,
                         "confidence": "" if v.confidence is None else v.confidence,
                         "status": "ok"})
    if failed:
        rows.append({"case": failed, "poses": "gt", "status": f"input error: {failed}: no air lumen"})
    with open(root / "results.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=TABLE_FIELDS, restval="")
        w.writeheader()
        w.writerows(rows)
    return root


@pytest.fixture()
def result(tmp_path):
    return make_result_dir(tmp_path / "result", n_patches=30, n_theta=24, n_len=30)


def _review(result_root, decision="accept", **kw):
    from colonmatch.scoring.store import load_summary
    from colonmatch.viewer.review import make_review

    return make_review(load_summary(result_root / "score"), "cpd", decision, **kw)


# ----- review.json -----

def test_review_json_holds_the_verdict_who_and_when(result, monkeypatch):
    from colonmatch.scoring.store import load_summary
    from colonmatch.viewer import review as rv

    written = []
    real = rv.json.dumps
    monkeypatch.setattr(rv.json, "dumps", lambda *a, **k: written.append(1) or real(*a, **k))
    r = _review(result.root, comment="  polyp 1 seen at 3 o'clock  ", reviewer="alice")
    path = rv.write_review(result.root, r)
    assert path == result.root / "review.json" and written
    doc = json.loads(path.read_text(encoding="utf-8"))
    assert doc["format"] == "colonmatch review" and doc["version"] == 1
    (got,) = doc["reviews"]
    v = load_summary(result.root / "score")["cpd"].verdict
    assert got["decision"] == "accept" and got["method"] == "cpd"
    assert (got["polyp_id"], got["patch_id"], got["confidence"]) == (1, v.patch_id, v.confidence)
    assert v.patch_id == result.polyp_patches[1]           # the known answer of the fixture
    assert got["comment"] == "polyp 1 seen at 3 o'clock" and got["reviewer"] == "alice"
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", got["time_utc"])
    import colonmatch

    assert got["colonmatch_version"] == colonmatch.__version__
    assert rv.load_review(result.root) == r
    # No temporary file left beside it, and no path in it.
    assert sorted(p.name for p in result.root.iterdir() if p.name.startswith(".review")) == []
    text = path.read_text(encoding="utf-8")
    assert str(result.root) not in text and "/tmp" not in text and not re.search(r'"/', text)


def test_the_default_reviewer_is_the_login_name(result):
    import getpass

    assert _review(result.root).reviewer == getpass.getuser()


def test_a_second_verdict_keeps_the_first(result):
    from colonmatch.viewer.review import load_review, load_reviews, write_review

    first = _review(result.root, "reject", comment="wrong fold", reviewer="alice")
    second = _review(result.root, "accept", reviewer="bob")
    write_review(result.root, first)
    write_review(result.root, second)
    assert load_reviews(result.root) == (first, second)       # newest last
    assert load_review(result.root) == second
    # The score folder names the same result folder's review.json.
    assert load_review(result.root / "score") == second


@pytest.mark.parametrize("bad", ["{not json", '{"format": "other", "reviews": []}',
                                 '{"format": "colonmatch review", "reviews": [{"decision": "maybe"}]}'])
def test_a_corrupt_review_json_is_named_and_never_overwritten(result, bad):
    from colonmatch.viewer.review import load_reviews, set_aside, write_review

    path = result.root / "review.json"
    path.write_text(bad, encoding="utf-8")
    with pytest.raises(InputError, match="review.json") as exc:
        load_reviews(result.root)
    assert exc.value.source == str(path)
    with pytest.raises(InputError, match="left as it is"):
        write_review(result.root, _review(result.root))
    assert path.read_text(encoding="utf-8") == bad
    # The user's action: set it aside (kept under another name), then a review saves.
    moved = set_aside(result.root)
    assert moved.read_text(encoding="utf-8") == bad and not path.exists()
    write_review(result.root, _review(result.root))
    assert len(load_reviews(result.root)) == 1


def test_bad_decision_comment_or_reviewer_is_refused(result):
    from colonmatch.viewer.review import MAX_COMMENT_CHARS

    with pytest.raises(InputError, match="valid: accept, reject, unsure"):
        _review(result.root, "maybe")
    with pytest.raises(InputError, match=f"at most {MAX_COMMENT_CHARS}"):
        _review(result.root, comment="x" * (MAX_COMMENT_CHARS + 1))
    for name in ("", "/home/alice", "a\nb", "x" * 65):
        with pytest.raises(InputError, match="reviewer"):
            _review(result.root, reviewer=name)


def test_review_panel_saves_and_shows_the_previous_review(tmp_path):
    """Through the single-case viewer: the GUI's Review folder as the app builds it."""
    from colonmatch.viewer.app import serve
    from colonmatch.viewer.review import load_review

    res = make_result_dir(tmp_path / "result", n_patches=30, n_theta=24, n_len=30)
    app = serve(res.root, port=0, block=False)
    try:
        panel = app.review
        assert panel.previous.content == "not reviewed yet"
        assert "polyp 1" in panel.answer.content
        panel.method.value = "icp-point"
        assert "no reported polyp in view" in panel.answer.content
        panel.comment.value, panel.reviewer.value = "fold, not a polyp", "carol"
        saved = []
        panel.on_saved = saved.append
        panel.buttons["reject"].value = True          # what a click does
        r = load_review(res.root)
        assert (r.decision, r.method, r.polyp_id, r.comment, r.reviewer) == (
            "reject", "icp-point", None, "fold, not a polyp", "carol")
        assert saved == [r]
        assert panel.status.content.startswith(f"saved {r.time_utc[11:19]} UTC by carol")
        assert "reject" in panel.previous.content and "carol" in panel.previous.content
        # A comment over the cap is not saved; the status says why, the text stays.
        panel.comment.value = "y" * 5000
        assert panel.save("accept") is None and "not saved" in panel.status.content
        assert load_review(res.root) == r and panel.comment.value == "y" * 5000
        # A corrupt review.json: reported in the panel, kept, the set-aside button shown.
        (res.root / "review.json").write_text("garbage", encoding="utf-8")
        panel.comment.value = "ok"
        assert panel.save("accept") is None
        assert panel.status.content.startswith("**not saved**: review\\.json: unreadable")
        assert (res.root / "review.json").read_text(encoding="utf-8") == "garbage"
        assert panel.set_aside.visible
        panel.set_aside.value = True
        assert not (res.root / "review.json").exists() and panel.save("accept") is not None
    finally:
        app.stop()


# ----- batch folders -----

def test_load_batch_reads_cases_answers_and_reviews(tmp_path):
    from colonmatch.viewer.batch import is_batch_dir, load_batch
    from colonmatch.viewer.review import write_review

    root = make_batch(tmp_path / "batch")
    write_review(root / "cases" / "c1__gt", _review(root / "cases" / "c1__gt", "unsure"))
    assert is_batch_dir(root) and not is_batch_dir(root / "cases" / "c0__gt")
    b = load_batch(root)
    assert [c.key for c in b.cases] == ["c0__gt", "c1__gt", "c2__gt"]
    assert [c.key for c in b.viewable] == ["c0__gt", "c1__gt"]
    assert b.methods == ("cpd", "icp-point")
    c0, c1, c2 = b.cases
    assert c0.status == "ok" and c0.result_dir == root / "cases" / "c0__gt"
    cpd = {a.method: a for a in c0.answers}["cpd"]
    assert cpd.answer_polyp == 1 and cpd.confidence is not None and cpd.log_ratio > 0
    assert {a.method: a for a in c0.answers}["icp-point"].answer_polyp is None
    assert (c0.review, c1.review) == (None, "unsure")
    assert c2.status == "failed" and c2.result_dir is None and "no air lumen" in c2.reason
    with pytest.raises(InputError, match="results.csv"):
        load_batch(root / "cases")


def test_a_case_name_cannot_lead_outside_the_batch(tmp_path):
    from colonmatch.viewer.batch import load_batch

    root = make_batch(tmp_path / "batch", failed=None)
    make_result_dir(tmp_path / "elsewhere__gt", n_patches=20, n_theta=16, n_len=20)
    from colonmatch.run.batch import TABLE_FIELDS

    with open(root / "results.csv", "a", newline="", encoding="utf-8") as fh:
        csv.DictWriter(fh, fieldnames=TABLE_FIELDS, restval="").writerow(
            {"case": "../../elsewhere", "poses": "gt", "method": "cpd", "status": "ok"})
    bad = load_batch(root).case("../../elsewhere__gt")
    assert bad.result_dir is None and "outside" in bad.reason


def test_batch_browser_steps_through_cases_and_records_reviews(tmp_path):
    from colonmatch.viewer.app import serve
    from colonmatch.viewer.batch import BatchBrowser
    from colonmatch.viewer.review import load_review

    root = make_batch(tmp_path / "batch")
    b = serve(root, port=0, block=False)
    try:
        assert isinstance(b, BatchBrowser)
        assert b.current == "c0__gt" and b.data.root == root / "cases" / "c0__gt"
        assert len(b.data.centers_mm) == CASES["c0"]
        assert b.prev.disabled and not b.next.disabled
        assert "▶ | c0" in b.table.content and "failed: input error" in b.table.content
        first_app = b.app
        b.next.value = True                           # what a click on Next does
        assert b.current == "c1__gt" and b.data.root == root / "cases" / "c1__gt"
        assert len(b.data.centers_mm) == CASES["c1"] and b.app is not first_app
        assert b.case.value == "c1__gt" and b.next.disabled and not b.prev.disabled
        b.next.value = True                           # the last case: Next does nothing
        assert b.current == "c1__gt"
        # The case's Review panel saves into that case's folder; the table shows it.
        b.app.review.comment.value = "matches the CTC report"
        b.app.review.buttons["accept"].value = True
        r = load_review(root / "cases" / "c1__gt")
        assert r.decision == "accept" and r.comment == "matches the CTC report"
        assert load_review(root / "cases" / "c0__gt") is None
        assert re.search(r"▶ \| c1 \| gt \|.*\| accept \|", b.table.content)
        # The dropdown goes back; the scene holds the first case's patches again.
        b.case.value = "c0__gt"
        assert b.data.root == root / "cases" / "c0__gt"
        assert len(b.app.scene.markers.batched_positions) == CASES["c0"]
    finally:
        b.stop()


def test_cli_view_names_the_batch(tmp_path, monkeypatch, capsys):
    import sys

    from colonmatch.cli import main
    from colonmatch.viewer.batch import BatchBrowser

    root = make_batch(tmp_path / "batch")
    monkeypatch.setattr(BatchBrowser, "wait", lambda self: self.stop())
    monkeypatch.setattr(sys, "argv", ["colonmatch", "view", str(root), "--port", "0"])
    with pytest.raises(SystemExit) as exc:
        main()
    out = capsys.readouterr().out
    assert exc.value.code in (0, None), out
    assert "batch batch: 3 cases (2 to show, 1 failed), methods cpd, icp-point" in out
    assert "note: c2__gt not shown: input error: c2: no air lumen" in out
    assert "showing c0__gt" in out and "open http://127.0.0.1:" in out


def test_a_review_of_an_older_answer_is_flagged(result):
    """After a rescore the answer may differ from the one reviewed: the panel says so."""
    import dataclasses

    import viser

    from colonmatch.scoring.store import load_summary
    from colonmatch.viewer.review import ReviewPanel, write_review

    r = _review(result.root, reviewer="alice")
    write_review(result.root, dataclasses.replace(r, patch_id=r.patch_id + 1))
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        panel = ReviewPanel(server.gui, result.root, load_summary(result.root / "score"))
        assert "answer has changed since" in panel.previous.content
        write_review(result.root, r)
        panel.method.value = "cpd"
        panel._show_previous()
        assert "changed" not in panel.previous.content and "1 earlier" in panel.previous.content
    finally:
        server.stop()

"""Hostile and careless files in the viewer, without a browser: every text a result or batch
folder feeds to the page comes out as text (no tag, link or image), a review.json that links
out of the folder is not read, a malformed review.json or results.csv is named, not a crash,
and an unusable ``--host`` is one line, at once.

Result folders travel between colleagues: what a file says must never run in the reader's
browser. The browser twin is tests/test_viewer_hostile_browser.py.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from colonmatch.errors import InputError
from tests.fixtures.synthetic.result_dir import make_result_dir

# A request to another server (127.0.0.2 is not the viewer's address) if ever rendered: viser
# renders raw HTML and images in markdown. The bare form is the one first reported.
IMG = '<img src="http://127.0.0.2:9/x">'
IMG_BARE = "<img src=http://127.0.0.2:9/x>"
MD_IMG = "![x](http://127.0.0.2:9/y)"
HOSTILE_METHOD = f"m {IMG} {MD_IMG}"
HOSTILE_CASE = "c<img src=x onerror=alert(1)>"          # a folder name: no slash
HOSTILE_TEXTS = [
    IMG, IMG_BARE, MD_IMG, "[a](javascript:alert(1))", "<script>alert(1)</script>",
    "<iframe src=//127.0.0.2:9/f>", "`code` **bold** _it_ ~~s~~ # h", "&lt;img&gt; &#60;img&#62;",
    "\\<img src=x>", "| a | b |\n|---|---|", "1. x", "> quote", "<http://127.0.0.2:9/a>",
    "[x]: http://127.0.0.2:9/ref", "x\n\n<img src=//127.0.0.2:9/p>", "www.example.org a@b.org",
    "http://127.0.0.2:9/auto", '<a href="http://127.0.0.2:9/">click</a>',
]
# Tags plain markdown may render to: structure and the panels' own emphasis, never content.
INERT_TAGS = {"p", "strong", "em", "table", "thead", "tbody", "tr", "th", "td", "ul", "li", "br"}


class _Html(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.tags, self.text = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)

    def handle_data(self, data):
        self.text.append(data)


def rendered(markdown: str) -> tuple[list[str], str]:
    """(tags, text) of ``markdown`` rendered as viser does (CommonMark, raw HTML, GFM tables)."""
    md = pytest.importorskip("markdown_it").MarkdownIt("commonmark", {"html": True})
    p = _Html()
    p.feed(md.enable("table").enable("strikethrough").render(markdown))
    return p.tags, "".join(p.text)


def assert_inert(markdown: str) -> str:
    """``markdown`` renders to no tag but the inert ones, and no URL can become an autolink;
    returns its text."""
    tags, text = rendered(markdown)
    assert set(tags) <= INERT_TAGS, (tags, markdown[:300])
    assert "://" not in markdown and "www." not in markdown, markdown[:300]
    return text


# ----- hostile folders (the browser test uses them too) -----

def hostile_review(root: Path, **fields) -> dict:
    """A review.json whose every free field holds a tag or a markdown image."""
    r = {"decision": "accept", "method": HOSTILE_METHOD, "polyp_id": 1, "patch_id": 6,
         "confidence": 0.9, "comment": f"{MD_IMG} {IMG_BARE}", "reviewer": "<b onclick=x>eve",
         "time_utc": IMG, "colonmatch_version": IMG}
    r.update(fields)
    doc = {"format": "colonmatch review", "version": 1, "reviews": [r]}
    (root / "review.json").write_text(json.dumps(doc), encoding="utf-8")
    return doc


def hostile_result(root: Path, **kw):
    """A synthetic result whose second method is named :data:`HOSTILE_METHOD` (scores.csv,
    summary.json, transforms.npz), with a hostile review.json and run.json."""
    res = make_result_dir(root, n_patches=20, n_theta=24, n_len=30, **kw)
    score = root / "score"
    rows = list(csv.reader(open(score / "scores.csv", newline="", encoding="utf-8")))
    for r in rows[1:]:
        r[1] = HOSTILE_METHOD if r[1] == "icp-point" else r[1]
    with open(score / "scores.csv", "w", newline="", encoding="utf-8") as fh:
        csv.writer(fh).writerows(rows)
    s = json.loads((score / "summary.json").read_text(encoding="utf-8"))
    s["methods"][HOSTILE_METHOD] = dict(s["methods"].pop("icp-point"), method=HOSTILE_METHOD)
    (score / "summary.json").write_text(json.dumps(s), encoding="utf-8")
    z = dict(np.load(score / "transforms.npz"))
    z[HOSTILE_METHOD] = z.pop("icp-point")
    np.savez(score / "transforms.npz", **z)
    (root / "run.json").write_text(json.dumps({IMG: 1, MD_IMG: 2}), encoding="utf-8")
    hostile_review(root)
    return res


def hostile_batch(root: Path) -> Path:
    """A batch: case c0 (the hostile result), a case named :data:`HOSTILE_CASE`, a failed case
    whose status is a tag; results.csv's method column and an extra header are hostile."""
    from colonmatch.run.batch import TABLE_FIELDS

    hostile_result(root / "cases" / "c0__gt")
    shutil.copytree(root / "cases" / "c0__gt", root / "cases" / f"{HOSTILE_CASE}__gt")
    rows = []
    for case in ("c0", HOSTILE_CASE):
        for m in ("cpd", HOSTILE_METHOD):
            rows.append({"case": case, "poses": "gt", "method": m, "best_patch": 6,
                         "answer_polyp": 1, "log_ratio": 1.0, "confidence": 0.9, "status": "ok"})
    rows.append({"case": "c2", "poses": "gt", "status": f"input error: {IMG} {MD_IMG}"})
    fields = [*TABLE_FIELDS, IMG]
    with open(root / "results.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, restval="")
        w.writeheader()
        w.writerows(rows)
    return root


def gui_texts(server) -> dict[str, list[str]]:
    """Every markdown, HTML and plotly text on the server's GUI, by kind."""
    import viser

    out = {"markdown": [], "html": [], "plotly": []}
    for container in list(server.gui._container_handle_from_uuid.values()):
        for h in getattr(container, "_children", {}).values():
            if isinstance(h, viser.GuiMarkdownHandle):
                out["markdown"].append(h.content)
            elif isinstance(h, viser.GuiHtmlHandle):
                out["html"].append(h.content)
            elif isinstance(h, viser.GuiPlotlyHandle):
                out["plotly"].append(h._plotly_json_str)
    return out


# ----- the one escaping function -----

@pytest.mark.parametrize("text", HOSTILE_TEXTS)
def test_plain_markdown_shows_each_hostile_text_as_itself(text):
    from colonmatch.viewer.panels import plain_markdown

    shown = assert_inert(plain_markdown(text))
    assert shown.split() == text.split()          # the same words: line breaks become spaces


def test_plain_markdown_cuts_breaks_controls_and_bidi():
    from colonmatch.viewer.panels import MAX_SHOWN_CHARS, plain_markdown, plain_text

    assert "\n" not in plain_markdown("a\r\n\nb\u2028c") and "\n" not in plain_text("a\nb")
    # U+202E would show "exe.gpj" as "jpg.exe"; NUL and ESC are not text either.
    assert plain_markdown("a\u202eb\u2066c\x00d\x1b") == "a\ufffdb\ufffdc\ufffdd\ufffd"
    huge = plain_markdown("x" * 10**6)
    assert len(huge) < MAX_SHOWN_CHARS + 100 and huge.endswith("more characters\\)")
    assert plain_text(IMG_BARE) == "&lt;img src=http://127.0.0.2:9/x&gt;"


# ----- every panel of a hostile result -----

def test_every_panel_of_a_hostile_result_is_inert(tmp_path):
    from colonmatch.viewer.app import serve

    root = tmp_path / HOSTILE_CASE
    hostile_result(root)
    app = serve(root, port=0, block=False)
    try:
        app.set_method(HOSTILE_METHOD)              # the method's name in every panel
        texts = gui_texts(app.server)
        shown = " ".join(assert_inert(md) for md in texts["markdown"])
        for s in (IMG, IMG_BARE, MD_IMG, HOSTILE_CASE, HOSTILE_METHOD):
            assert s in shown, s                    # shown, as text
        assert "<b onclick" in shown                # the reviewer's name
        for h in texts["html"]:
            assert "<img" not in h and "&lt;img" in h
        for fig in texts["plotly"]:
            assert "<img" not in json.loads(fig)["layout"]["title"]["text"]
        assert "<img" not in app.review.previous.content
    finally:
        app.stop()


def test_batch_table_header_and_cells_are_escaped(tmp_path):
    from colonmatch.viewer.batch import load_batch, table_markdown

    batch = load_batch(hostile_batch(tmp_path / "batch"))
    shown = assert_inert(table_markdown(batch, f"{HOSTILE_CASE}__gt"))
    for s in (HOSTILE_METHOD, HOSTILE_CASE, IMG, MD_IMG):
        assert s in shown, s
    assert batch.case("c0__gt").review == "accept"


# ----- review.json: what is read, and a malformed one -----

def test_a_review_json_linking_out_is_not_read(tmp_path):
    from colonmatch.viewer.app import serve
    from colonmatch.viewer.review import load_reviews

    res = make_result_dir(tmp_path / "result", n_patches=20, n_theta=24, n_len=30)
    secret = tmp_path / "elsewhere"
    secret.mkdir()
    doc = hostile_review(secret, comment="SECRET-FROM-OUTSIDE", method="cpd", time_utc="t")
    (res.root / "review.json").symlink_to(secret / "review.json")
    with pytest.raises(InputError, match="links outside the result folder") as exc:
        load_reviews(res.root)
    assert str(tmp_path / "elsewhere") not in exc.value.problem      # no path on the page
    app = serve(res.root, port=0, block=False)
    try:
        panel = app.review
        assert "review.json unreadable" in panel.previous.content
        assert "SECRET" not in panel.previous.content and panel.set_aside.visible
        assert panel.save("accept") is None               # never written through the link
    finally:
        app.stop()
    assert json.loads((secret / "review.json").read_text(encoding="utf-8")) == doc
    assert (res.root / "review.json").is_symlink()


def _deep(n: int) -> str:
    return '{"format": "colonmatch review", "reviews": ' + "[" * n + "]" * n + "}"


MALFORMED = {
    "confidence 'high'": dict(confidence="high"),
    "confidence NaN": dict(confidence=float("nan")),
    "confidence 7": dict(confidence=7),
    "patch_id a string": dict(patch_id="6"),
    "polyp_id true": dict(polyp_id=True),
    "method a number": dict(method=5),
    "method 10^5 characters": dict(method="m" * 10**5),
    "time_utc a list": dict(time_utc=[IMG]),
}


@pytest.mark.parametrize("fields", MALFORMED.values(), ids=MALFORMED.keys())
def test_a_malformed_review_is_named_and_kept(tmp_path, fields):
    from colonmatch.viewer.review import load_reviews

    res = make_result_dir(tmp_path / "result", n_patches=20, n_theta=24, n_len=30)
    hostile_review(res.root, **fields)
    before = (res.root / "review.json").read_bytes()
    with pytest.raises(InputError, match="unreadable review file") as exc:
        load_reviews(res.root)
    assert exc.value.source == str(res.root / "review.json")
    assert (res.root / "review.json").read_bytes() == before


@pytest.mark.parametrize("text", ["[1, 2]", '"a string"', "null", _deep(100_000),
                                  '{"format": "colonmatch review", "reviews": {"0": {}}}',
                                  '{"format": "colonmatch review", "reviews": ["decision"]}'],
                         ids=["a list", "a string", "null", "nested 10^5 deep", "reviews a dict",
                              "a review a string"])
def test_a_review_json_of_the_wrong_shape_is_a_note_in_the_viewer(tmp_path, text):
    from colonmatch.viewer.app import serve

    res = make_result_dir(tmp_path / "result", n_patches=20, n_theta=24, n_len=30)
    (res.root / "review.json").write_text(text, encoding="utf-8")
    app = serve(res.root, port=0, block=False)
    try:
        assert app.review.previous.content.startswith("**review.json unreadable**")
        assert app.review.save("accept") is None
    finally:
        app.stop()
    assert (res.root / "review.json").read_text(encoding="utf-8") == text


def test_the_viewer_of_a_review_with_confidence_high_starts(tmp_path):
    """The case that stopped the viewer with a traceback."""
    from colonmatch.viewer.app import serve

    res = make_result_dir(tmp_path / "result", n_patches=20, n_theta=24, n_len=30)
    hostile_review(res.root, method="cpd", confidence="high")
    app = serve(res.root, port=0, block=False)
    try:
        assert "confidence" in app.review.previous.content and app.review.set_aside.visible
    finally:
        app.stop()


@pytest.mark.parametrize("make", ["/dev/zero", "loop", "dangling", "1 GB", "folder"])
def test_a_review_json_that_is_no_file_of_ours_is_not_read(tmp_path, make):
    from colonmatch.viewer.review import load_reviews

    res = make_result_dir(tmp_path / "result", n_patches=20, n_theta=24, n_len=30)
    path = res.root / "review.json"
    if make == "/dev/zero":
        path.symlink_to("/dev/zero")
    elif make in ("loop", "dangling"):
        path.symlink_to("review.json" if make == "loop" else "nowhere.json")
    elif make == "1 GB":
        with open(path, "wb") as fh:
            fh.truncate(1 << 30)              # sparse: no disk used
    else:
        path.mkdir()
    with pytest.raises(InputError, match="not read; it is left as it is"):
        load_reviews(res.root)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no named pipes")
def test_a_review_json_that_is_a_pipe_is_not_read_nor_replaced(tmp_path):
    from colonmatch.viewer.review import load_reviews

    res = make_result_dir(tmp_path / "result", n_patches=20, n_theta=24, n_len=30)
    os.mkfifo(res.root / "review.json")
    with pytest.raises(InputError, match="not a regular file"):
        load_reviews(res.root)              # returns at once: a read would wait for a writer


# ----- results.csv -----

def _batch_table(root: Path, rows: list[list[str]], header: list[str] | None = None) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    header = header or ["case", "poses", "method", "best_patch", "answer_polyp", "log_ratio",
                        "confidence", "status"]
    with open(root / "results.csv", "w", newline="", encoding="utf-8") as fh:
        csv.writer(fh).writerows([header, *rows])
    return root


BAD_TABLES = {
    "answer_polyp not a number": [["c0", "gt", "cpd", "6", "abc", "1", "0.9", "ok"]],
    "confidence 'high'": [["c0", "gt", "cpd", "6", "1", "1", "high", "ok"]],
    "a short row": [["c0", "gt"]],
    "a 200 kB cell": [["c0", "gt", "cpd", "6", "1", "1", "0.9", "x" * 200_000]],
    "100 methods": [["c0", "gt", f"m{i}", "6", "1", "1", "0.9", "ok"] for i in range(100)],
    "a NUL in a case name": [["c\x000", "gt", "cpd", "6", "1", "1", "0.9", "ok"]],
}


@pytest.mark.parametrize("rows", BAD_TABLES.values(), ids=BAD_TABLES.keys())
def test_a_bad_results_csv_is_named(tmp_path, rows):
    from colonmatch.viewer.batch import load_batch

    root = _batch_table(tmp_path / "batch", rows)
    with pytest.raises(InputError) as exc:
        load_batch(root)
    assert exc.value.source == str(root / "results.csv")


def test_a_results_csv_linking_out_is_not_read(tmp_path):
    from colonmatch.viewer.batch import load_batch

    elsewhere = _batch_table(tmp_path / "elsewhere", [["c0", "gt", "cpd", "6", "1", "1", "0.9", "ok"]])
    (tmp_path / "batch").mkdir()
    (tmp_path / "batch" / "results.csv").symlink_to(elsewhere / "results.csv")
    with pytest.raises(InputError, match="outside the result folder"):
        load_batch(tmp_path / "batch")


def test_a_results_csv_saved_by_excel_loads(tmp_path):
    """A byte-order mark before the header, as Excel writes "CSV UTF-8"."""
    from colonmatch.viewer.batch import load_batch

    root = _batch_table(tmp_path / "batch", [["c0", "gt", "cpd", "6", "1", "1", "0.9", "ok"]])
    (root / "results.csv").write_bytes(b"\xef\xbb\xbf" + (root / "results.csv").read_bytes())
    assert [c.key for c in load_batch(root).cases] == ["c0__gt"]


def test_wide_results_csv_and_odd_case_names_load(tmp_path):
    """10^5 columns (only the known ones are read), a ``..`` case and NaN / inf numbers."""
    from colonmatch.viewer.batch import load_batch, table_markdown

    header = ["case", "poses", "method", "answer_polyp", "confidence", "log_ratio", "status",
              *(f"x{i}" for i in range(100_000))]
    rows = [["..", "gt", "cpd", "1", "nan", "inf", "ok"], ["../../etc", "gt", "cpd", "", "", "", "ok"]]
    batch = load_batch(_batch_table(tmp_path / "batch", rows, header))
    assert all(c.result_dir is None for c in batch.cases)
    assert "outside the batch" in batch.cases[0].reason + batch.cases[1].reason
    assert_inert(table_markdown(batch))


def test_cli_view_bad_results_csv_is_one_line(tmp_path):
    root = _batch_table(tmp_path / "batch", BAD_TABLES["answer_polyp not a number"])
    p = subprocess.run([sys.executable, "-m", "colonmatch", "view", str(root), "--port", "0"],
                       capture_output=True, text=True, encoding="utf-8", errors="replace", timeout=60)
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
    assert p.returncode == 2 and len(lines) == 1 and "results.csv" in lines[0], p.stderr
    assert "Traceback" not in p.stderr


# ----- --host -----

@pytest.mark.parametrize("host", ["999.1.1.1", "no-such-host.invalid"])
def test_cli_view_unusable_host_is_one_line_at_once(tmp_path, host):
    res = make_result_dir(tmp_path / "result", n_patches=20, n_theta=24, n_len=30)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "colonmatch", "view", str(res.root), "--host", host],
                       capture_output=True, text=True, encoding="utf-8", errors="replace", timeout=60)
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
    assert p.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: --host:"), p.stderr
    assert "Traceback" not in p.stderr and time.perf_counter() - t0 < 30
    assert sorted(os.listdir(tmp_path)) == ["result"]


def test_serve_checks_the_host_before_reading(tmp_path):
    from colonmatch.viewer.access import check_host
    from colonmatch.viewer.app import serve

    check_host("127.0.0.1")
    check_host("localhost")
    # Not this machine's (TEST-NET-1), and a name DNS cannot carry (a label over 63 characters).
    with pytest.raises(InputError, match="not an address of this machine"):
        check_host("192.0.2.1")
    with pytest.raises(InputError, match="^--host: 'hhh"):
        check_host("h" * 300)
    with pytest.raises(InputError, match="^host: '999.1.1.1'"):
        serve(tmp_path / "nothing-here", host="999.1.1.1", block=False)


def test_cli_view_prints_no_terminal_escape_from_a_file(tmp_path, monkeypatch, capsys):
    """A failed case's status with an OSC 52 sequence (some terminals then set the clipboard)
    and a bidi override in a method name are printed as U+FFFD."""
    from colonmatch.cli import main
    from colonmatch.viewer.batch import BatchBrowser

    root = hostile_batch(tmp_path / "batch")
    rows = list(csv.reader(open(root / "results.csv", newline="", encoding="utf-8")))
    rows[-1][rows[0].index("status")] = "input error: \x1b]52;c;cm0gLXJmIH4=\x07 \u202eexe.txt"
    with open(root / "results.csv", "w", newline="", encoding="utf-8") as fh:
        csv.writer(fh).writerows(rows)
    monkeypatch.setattr(BatchBrowser, "wait", lambda self: self.stop())
    monkeypatch.setattr(sys, "argv", ["colonmatch", "view", str(root), "--port", "0"])
    with pytest.raises(SystemExit) as exc:
        main()
    out = capsys.readouterr().out
    assert exc.value.code in (0, None), out
    assert "\x1b" not in out and "\x07" not in out and "\u202e" not in out
    assert "note: c2__gt not shown: input error: \ufffd]52;c;cm0gLXJmIH4=\ufffd \ufffdexe.txt" in out

"""Outputs never destroy inputs (docs/design.md, "Command-line contract").

An ``--out`` that is, holds or lies inside an input is refused with or without ``--overwrite``;
``--overwrite`` replaces only a folder colonmatch wrote (it holds ``.colonmatch``); an ``--out``
under a file is one error line; SIGTERM and Ctrl-C stop at once and leave nothing behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from colonmatch.cli import main
from colonmatch.errors import InputError
from colonmatch.io.atomic import MARKER, atomic_dir, check_output

ROOT = Path(__file__).resolve().parents[1]


def _cli(monkeypatch, capsys, *args) -> tuple[int, list[str]]:
    """Exit status and stderr lines of ``colonmatch ARGS`` through ``main`` (its error handling)."""
    monkeypatch.setattr(sys, "argv", ["colonmatch", *map(str, args)])
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        main()
    return exit_.value.code, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def _files(root: Path) -> dict:
    """Every file under ``root`` with its bytes (hidden ones included: a `.part` shows)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _refused(monkeypatch, capsys, root: Path, out, *args, says: str) -> None:
    """``colonmatch ARGS`` exits 2 with one line naming ``out``, and nothing under ``root`` moved."""
    before = sorted(str(p.relative_to(root)) for p in root.rglob("*")), _files(root)
    code, err = _cli(monkeypatch, capsys, *args)
    assert code == 2, err
    assert len(err) == 1 and str(out) in err[0] and says in err[0], err
    assert (sorted(str(p.relative_to(root)) for p in root.rglob("*")), _files(root)) == before


@pytest.fixture(scope="module")
def case(tmp_path_factory) -> Path:
    """A case folder as `colonmatch phantom` leaves it (marked), with a tiny real CT."""
    from colonmatch.io.ct import write_ct
    from tests.fixtures.synthetic.torus_ct import Torus, make_volume

    root = tmp_path_factory.mktemp("safe") / "case"
    root.mkdir()
    write_ct(root / "ct.nii.gz", make_volume(Torus(centre_mm=np.zeros(3))))
    (root / "video.mp4").write_bytes(b"the user's only video")
    (root / "intrinsics.json").write_text('{"the": "intrinsics"}\n')
    (root / "truth.json").write_text('{"the": "truth"}\n')
    (root / MARKER).write_text("colonmatch phantom\n")
    return root


def _score_inputs(root: Path, n_patches: int, *, marked: bool = True) -> tuple[Path, Path]:
    """A CTC folder (as `colonmatch ctc` writes it) and an OC cloud of its first polyp."""
    import open3d as o3d

    from colonmatch.ctc import PatchSet, write_patches
    from tests.fixtures.synthetic.colon import cut_oc_view, extract_patches, synthetic_colon

    colon = synthetic_colon(3, length_mm=110.0, n_polyps=2)
    sp = extract_patches(colon, n_patches=n_patches, radius_mm=15.0)
    ctc = root / "ctc"
    ctc.mkdir(parents=True)
    write_patches(ctc, PatchSet(sp.centers_mm, sp.normals, sp.labels, sp.polyp_ids, sp.offsets,
                                sp.points_mm, sp.all_point_normals, sp.radius_mm, "{}"))
    o3d.io.write_triangle_mesh(str(ctc / "colon.ply"), colon.mesh)
    if marked:
        (ctc / MARKER).write_text("colonmatch ctc\n")
    view = cut_oc_view(colon.mesh, colon.polyp_centers[0], colon.polyp_normals[0], seed=5,
                       n_points=600)
    o3d.io.write_point_cloud(str(root / "cloud.ply"),
                             o3d.geometry.PointCloud(o3d.utility.Vector3dVector(view.points)))
    return root / "cloud.ply", ctc


@pytest.fixture(scope="module")
def score_inputs(tmp_path_factory) -> tuple[Path, Path]:
    return _score_inputs(tmp_path_factory.mktemp("score"), 6)


# The must-haves: never delete or replace an input, never write into a folder being read.

@pytest.mark.parametrize("overwrite", [False, True])
@pytest.mark.parametrize("out, says", [(".", "holds the input"), ("ct.nii.gz", "not a folder")])
def test_ctc_never_writes_over_its_case(monkeypatch, capsys, case, out, says, overwrite):
    out = case / out if out != "." else case
    _refused(monkeypatch, capsys, case.parent, out, "ctc", case / "ct.nii.gz", "--out", out,
             "--patches", "20", *(["--overwrite"] if overwrite else []), says=says)


@pytest.mark.parametrize("out, says", [("ctc", "is the input"), ("ctc/sub", "lies inside"),
                                       (".", "holds the input")])
def test_score_never_writes_over_or_into_the_ctc_folder(monkeypatch, capsys, score_inputs, out, says):
    cloud, ctc = score_inputs
    out = cloud.parent / out
    _refused(monkeypatch, capsys, cloud.parent, out, "score", cloud, ctc, "--out", out,
             "--method", "cpd", "--overwrite", says=says)


def test_run_never_writes_over_its_case(monkeypatch, capsys, case):
    _refused(monkeypatch, capsys, case.parent, case, "run", case, "--out", case, "--overwrite",
             says="holds the input")
    # run reads the case's files, not the folder: a result beside them is allowed.
    inputs = [case / n for n in ("ct.nii.gz", "video.mp4", "intrinsics.json", "truth.json")]
    check_output(case / "result", inputs=inputs)
    with pytest.raises(InputError, match="lies inside the input folder"):
        check_output(case / "frames" / "result", inputs=[*inputs, case / "frames"])


def test_crop_never_writes_into_the_reconstruction(monkeypatch, capsys, tmp_path):
    rec = tmp_path / "recon"
    rec.mkdir()
    (rec / "cloud.ply").write_text("the user's cloud")
    _refused(monkeypatch, capsys, tmp_path, rec / "crop", "crop", rec, "--out", rec / "crop",
             says="lies inside the input folder")


def test_an_input_behind_a_symbolic_link_is_still_an_input(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "cloud.ply").write_text("mine")
    (tmp_path / "link").symlink_to(tmp_path / "data")
    with pytest.raises(InputError, match="holds the input"):
        check_output(tmp_path / "data", inputs=[tmp_path / "link" / "cloud.ply"], overwrite=True)
    with pytest.raises(InputError, match="symbolic link"):
        check_output(tmp_path / "link", overwrite=True)


@pytest.mark.parametrize("command", ["phantom", "ctc", "reconstruct", "crop", "score", "run",
                                     "demo", "batch"])
def test_out_under_a_file_is_one_line(monkeypatch, capsys, tmp_path, case, score_inputs, command):
    cloud, ctc = score_inputs
    (tmp_path / "recon").mkdir()
    some = tmp_path / "some.txt"
    some.write_text("a file")
    out = some / "x"
    args = {"phantom": ["phantom", out, "--size", "64x32", "--frames", "2"],
            "ctc": ["ctc", case / "ct.nii.gz", "--out", out],
            "reconstruct": ["reconstruct", case / "video.mp4", "--intrinsics",
                            case / "intrinsics.json", "--out", out],
            "crop": ["crop", tmp_path / "recon", "--out", out],
            "score": ["score", cloud, ctc, "--out", out],
            "run": ["run", case, "--out", out],
            "demo": ["demo", "--out", out],
            "batch": ["batch", case, "--out", out]}[command]
    _refused(monkeypatch, capsys, tmp_path, some, *args, says="is a file")


# --overwrite replaces only what colonmatch wrote, and only once the new result is complete.

def test_overwrite_replaces_a_colonmatch_folder_only(monkeypatch, capsys, tmp_path, score_inputs):
    cloud, ctc = score_inputs
    out = tmp_path / "score"
    args = ["score", cloud, ctc, "--out", out, "--method", "cpd"]
    assert _cli(monkeypatch, capsys, *args)[0] == 0
    assert (out / MARKER).read_text(encoding="utf-8", errors="replace") == "colonmatch score\n"
    code, err = _cli(monkeypatch, capsys, *args)
    assert code == 2 and "--overwrite" in err[0]
    (out / "scores.csv").write_text("stale")
    assert _cli(monkeypatch, capsys, *args, "--overwrite")[0] == 0
    assert (out / "scores.csv").read_text(encoding="utf-8", errors="replace").startswith("patch_id,")

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    _refused(monkeypatch, capsys, tmp_path, mine, "score", cloud, ctc, "--out", mine,
             "--method", "cpd", "--overwrite", says="not a colonmatch output")


def test_the_old_folder_stays_until_the_new_one_is_complete(tmp_path):
    out = tmp_path / "out"
    with atomic_dir(out, command="ctc") as tmp:
        (tmp / "a.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_dir(out, overwrite=True, command="ctc") as tmp:
        (tmp / "a.txt").write_text("half")
        raise RuntimeError("crash")
    assert _files(tmp_path) == {"out/.colonmatch": b"colonmatch ctc\n", "out/a.txt": b"old"}
    with atomic_dir(out, overwrite=True, command="crop") as tmp:
        (tmp / "b.txt").write_text("new")
    assert _files(tmp_path) == {"out/.colonmatch": b"colonmatch crop\n", "out/b.txt": b"new"}


# Signals: the same clean stop as Ctrl-C, at once, nothing left behind.

def _wait_for(path: Path, text: str, proc, timeout_s: float = 60.0) -> None:
    t0 = time.monotonic()
    while text not in path.read_text(errors="replace"):
        assert proc.poll() is None, path.read_text(errors="replace")
        assert time.monotonic() - t0 < timeout_s, path.read_text(errors="replace")
        time.sleep(0.05)


def _stop(proc, signum) -> float:
    """Send ``signum``; the seconds until ``proc`` exits."""
    t0 = time.monotonic()
    proc.send_signal(signum)
    try:
        proc.wait(timeout=30)
    finally:
        proc.kill()
    return time.monotonic() - t0


def test_sigterm_stops_scoring_within_2_s(tmp_path):
    cloud, ctc = _score_inputs(tmp_path / "in", 60)
    out, err = tmp_path / "out", tmp_path / "stderr.txt"
    with open(err, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "colonmatch", "score", str(cloud), str(ctc),
                                 "--out", str(out), "--method", "matcher", "--workers", "2"],
                                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=fh)
    _wait_for(err, "matcher:", proc)         # the patch loop (about 10 s on 2 cores)
    time.sleep(0.5)
    stopped_s = _stop(proc, signal.SIGTERM)
    lines = [ln for ln in err.read_text(encoding="utf-8", errors="replace").replace("\r", "\n").splitlines() if ln.strip()]
    assert proc.returncode == 143, lines
    assert lines[-1].endswith("interrupted: nothing written"), lines
    assert stopped_s < 2.0, stopped_s
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "stderr.txt"]


SLOW = """
import sys, time
from colonmatch.cli import app, main
from colonmatch.io.atomic import atomic_dir

@app.command("slow")
def slow(out: str) -> None:
    with atomic_dir(out) as tmp:
        (tmp / "half.txt").write_text("half written")
        print("open", flush=True)
        time.sleep(60)

sys.argv = ["colonmatch", "slow", sys.argv[1]]
main()
"""


@pytest.mark.parametrize("signum, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_removes_the_temporary_folder(tmp_path, signum, status):
    log = tmp_path / "stdout.txt"
    with open(log, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-c", SLOW, str(tmp_path / "work" / "out")],
                                cwd=ROOT, stdout=fh, stderr=subprocess.PIPE, text=True, encoding="utf-8", errors="replace",
                                env={**os.environ, "PYTHONPATH": str(ROOT)})
    _wait_for(log, "open", proc)
    assert [p.name for p in (tmp_path / "work").iterdir()][0].endswith(".part")
    assert _stop(proc, signum) < 2.0
    assert proc.returncode == status
    assert proc.stderr.read().strip().splitlines() == ["interrupted: nothing written"]
    assert list((tmp_path / "work").iterdir()) == []


@pytest.mark.slow
def test_overwrite_keeps_the_reviewers_verdicts(sweep_case, tmp_path):
    """A result's review.json is the user's work: `run --overwrite` carries it over."""
    from colonmatch.run import RunSettings, run_case
    from colonmatch.scoring.store import load_summary
    from colonmatch.viewer.review import load_reviews, make_review, write_review

    settings = RunSettings(poses="gt", methods=("cpd",))
    out = tmp_path / "result"
    run_case(sweep_case, out, settings=settings, echo=lambda *_: None)
    write_review(out, make_review(load_summary(out / "score"), "cpd", "accept",
                                  comment="checked against the slices", reviewer="tester"))
    before = load_reviews(out)
    run_case(sweep_case, out, settings=settings, overwrite=True, echo=lambda *_: None)
    assert load_reviews(out) == before and before[0].comment == "checked against the slices"

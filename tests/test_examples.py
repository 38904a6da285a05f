"""The examples the README names run, as a user would run them, and give the right answers."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(*args, timeout=600) -> str:
    r = subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, encoding="utf-8", errors="replace",
                       timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def test_phantom_pictures(small_paper_case, tmp_path):
    _run(EXAMPLES / "01_phantom_pictures.py", small_paper_case, "--out", tmp_path, timeout=300)
    for name in ("contact_sheet.png", "phantom_mesh.png"):
        assert (tmp_path / name).stat().st_size > 20_000


@pytest.mark.slow
def test_stage_examples_find_the_polyp(sweep_case, tmp_path):
    """02 (CTC) -> 03 (reconstruction) -> 04 (CPD vs ICP): each stage's example, chained."""
    import json

    target = json.loads((sweep_case / "truth.json").read_text(encoding="utf-8"))["target_polyp_id"]
    out = _run(EXAMPLES / "02_ctc_patches.py", sweep_case, tmp_path)
    assert re.search(rf"polyp {target} -> patch \d+", out)
    out = _run(EXAMPLES / "03_reconstruct.py", sweep_case, tmp_path)
    median = float(re.search(r"median ([0-9.]+) mm", out).group(1))
    assert median < 1.0, out                          # given poses: the cloud lies on the wall
    out = _run(EXAMPLES / "04_score_cpd_vs_icp.py", tmp_path)
    # The paper's yardstick for CPD: σ lower at the viewed polyp than at the other polyp. On
    # one machine CPD also put it first of all 370 patches; on another a fold came first
    # (target rank 2, the other polyp 18): the figures are not yet machine-independent.
    line = re.search(r"^cpd .*$", out, re.MULTILINE)
    assert line, out
    ranks = {int(p): int(r) for p, r in re.findall(r"polyp (\d+) rank (\d+)", line.group(0))}
    assert target in ranks and len(ranks) >= 2, out
    assert all(ranks[target] < r for p, r in ranks.items() if p != target), out
    assert ranks[target] <= 3, out


@pytest.mark.slow
def test_run_case_example_names_the_polyp(sweep_case, tmp_path):
    import json

    target = json.loads((sweep_case / "truth.json").read_text(encoding="utf-8"))["target_polyp_id"]
    out = _run(EXAMPLES / "05_run_case.py", sweep_case, tmp_path / "result", "--poses", "gt")
    assert re.search(rf"^matcher\s+polyp {target}\b", out, re.MULTILINE), out
    assert (tmp_path / "result" / "report.md").is_file()


def test_calibrate_example_recovers_the_camera(tmp_path):
    from colonmatch.io.intrinsics import write_intrinsics
    from tests.fixtures.checkerboard import render_checkerboard, write_checkerboard

    views = render_checkerboard(model="fisheye", n_views=15, seed=0)
    board = write_checkerboard(tmp_path / "board", views)
    write_intrinsics(tmp_path / "true.json", views.intrinsics)
    out = _run(EXAMPLES / "06_calibrate.py", board / "frames", "--board", "9x6", "--square", "10",
               "--model", "fisheye", "--truth", tmp_path / "true.json",
               "--out", tmp_path / "K.json", timeout=300)
    assert (tmp_path / "K.json").is_file()
    assert float(re.search(r"RMS reprojection error ([0-9.]+) px", out).group(1)) < 0.3
    for name in ("fx", "fy", "cx", "cy"):
        error_pct = float(re.search(rf"{name}: .*\(([-+0-9.]+) %\)", out).group(1))
        assert abs(error_pct) < 0.5, out

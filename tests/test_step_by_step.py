"""The README's step-by-step block, run as written, gives the `scores.csv` of `colonmatch run`.

The block is read from README.md itself (between the ``step-by-step`` markers), so the README
cannot drift from what runs. Marked slow: two reconstructions and two scorings of a small
`paper` phantom.
"""

from __future__ import annotations

import os
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from colonmatch.cli import _register, app

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_steps() -> list[list[str]]:
    text = README.read_text(encoding="utf-8")
    block = text.split("<!-- step-by-step -->", 1)[1].split("<!-- /step-by-step -->", 1)[0]
    lines = [ln.strip() for ln in block.splitlines() if ln.strip().startswith("colonmatch ")]
    return [shlex.split(ln)[1:] for ln in lines]


def test_the_readme_block_covers_every_stage():
    commands = [s[0] for s in readme_steps()]
    assert commands == ["phantom", "ctc", "reconstruct", "crop", "score"]


@pytest.mark.slow
def test_readme_steps_give_the_scores_of_run(tmp_path):
    _register()
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        for args in readme_steps():
            r = CliRunner().invoke(app, args)
            assert r.exit_code == 0, (args, r.output, r.exception)
        r = CliRunner().invoke(app, ["run", "case", "--out", "run", "--poses", "gt",
                                     "--method", "matcher", "--method", "cpd"])
        assert r.exit_code == 0, (r.output, r.exception)
    finally:
        os.chdir(cwd)
    steps = (tmp_path / "res" / "score" / "scores.csv").read_bytes()
    assert steps == (tmp_path / "run" / "score" / "scores.csv").read_bytes()
    assert (tmp_path / "res" / "crop" / "cloud.ply").read_bytes() == (
        tmp_path / "run" / "crop" / "cloud.ply").read_bytes()
    # And the answer is the right one: the sweep looks at the 15 mm polyp (id 2).
    from colonmatch.scoring import load_score_dir, paper_figures, target_polyp

    figs = paper_figures(load_score_dir(tmp_path / "res" / "score"),
                         target_polyp(tmp_path / "case" / "truth.json"))
    assert {f.method: f.correct_rank for f in figs} == {"matcher": 1, "cpd": 1}

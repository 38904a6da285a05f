"""The same inputs give the same bytes, whatever the number of threads or cores.

A small tracked case runs twice in fresh processes: on two worker threads with every core,
then on one thread pinned to one core (``taskset``, where there is one). The poses, the
reconstructed and cropped clouds and the score table must be byte-identical, for our
methods and for Open3D's point-to-plane ICP, which varied from run to run before its
threads were fixed (``colonmatch.threads``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

RUN = """
import sys
from colonmatch.ctc import CTCSettings
from colonmatch.registration.settings import ScoreSettings
from colonmatch.run import RunSettings, run_case
s = RunSettings(poses="track", methods=("matcher", "cpd", "icp-plane"),
                ctc=CTCSettings(n_patches=40), score=ScoreSettings(progress=False))
run_case(sys.argv[1], sys.argv[2], settings=s.with_workers(int(sys.argv[3])),
         echo=lambda *_: None)
"""

SAME = ("recon/poses.txt", "recon/cloud.ply", "crop/cloud.ply", "score/scores.csv",
        "score/transforms.npz")


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    from colonmatch.phantom import make_phantom

    out = tmp_path_factory.mktemp("repro") / "case"
    # 1280x360: at 640x180 the tracker found too little parallax (8.4 px, needs 12) on one
    # machine and not on another: the case must track everywhere for the bytes to compare.
    make_phantom(out, seed=0, preset="paper", width=1280, height=360, n_frames=16,
                 spacing_mm=(1.4, 1.4, 2.0), progress=False)
    return out


def _run(case: Path, out: Path, workers: int, one_core: bool) -> None:
    cmd = [sys.executable, "-c", RUN, str(case), str(out), str(workers)]
    if one_core and shutil.which("taskset"):
        cmd = ["taskset", "-c", "0", *cmd]
    subprocess.run(cmd, check=True, env={**os.environ, "PYTHONHASHSEED": "0"})


def test_same_bytes_on_one_core_and_two(case, tmp_path):
    _run(case, tmp_path / "a", workers=2, one_core=False)
    _run(case, tmp_path / "b", workers=1, one_core=True)
    for name in SAME:
        a, b = (tmp_path / x / name for x in ("a", "b"))
        assert a.read_bytes() == b.read_bytes(), f"{name} differs"
    # Not vacuous: the run tracked the camera and scored every patch with all three.
    poses = (tmp_path / "a/recon/poses.txt").read_text("utf-8").splitlines()
    assert len([p for p in poses if not p.startswith("#")]) == 16
    rows = (tmp_path / "a/score/scores.csv").read_text("utf-8").splitlines()
    assert len(rows) == 1 + 3 * 40

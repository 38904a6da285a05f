"""`colonmatch ctc` on the command line: thin over extract_ctc, one-line errors with exit 2."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from colonmatch.errors import InputError
from colonmatch.io.ct import write_ct
from tests.fixtures.synthetic.torus_ct import Torus, make_volume, rotation


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    torus = Torus(centre_mm=np.array([-30.0, 20.0, -400.0]))
    write_ct(root / "ct.nii.gz", make_volume(torus, direction=rotation([0.2, 1.0, 0.1], 0.5)))
    (root / "polyps.csv").write_text("polyp_id,x,y,z,diameter_mm\n"
                                     + "2,{:.3f},{:.3f},{:.3f},7\n".format(*torus.polyp_base_mm))
    return root, torus


def _invoke(args):
    from colonmatch.cli import _register, app

    _register()
    return CliRunner().invoke(app, args)


def test_cli_writes_the_ctc_folder_and_a_summary(case):
    root, torus = case
    out = root / "out"
    res = _invoke(["ctc", str(root / "ct.nii.gz"), "--out", str(out), "--patches", "40", "--patch-radius", "6",
                   "--annotations", str(root / "polyps.csv"), "--air-threshold", "-750"])
    assert res.exit_code == 0, res.output
    assert "40 patches" in res.output and "polyp 2: patch 0" in res.output and "ml" in res.output
    report = json.loads((out / "ctc.json").read_text())
    assert report["settings"]["n_patches"] == 40 and report["settings"]["patch_radius_mm"] == 6.0
    assert report["settings"]["air_threshold_hu"] == -750.0
    c = np.loadtxt(out / "patches.csv", delimiter=",", skiprows=1, usecols=(1, 2, 3))
    # The CSV's centre of the polyp patch is the annotated point, to the written precision.
    assert np.abs(c[0] - torus.polyp_base_mm).max() < 1e-3


def test_cli_seed_point_outside_is_an_input_error(case):
    root, _ = case
    res = _invoke(["ctc", str(root / "ct.nii.gz"), "--out", str(root / "bad"), "--seed-point", "0", "0", "0"])
    assert isinstance(res.exception, InputError)
    assert "outside the CT volume" in str(res.exception)
    assert not (root / "bad").exists()


def test_console_script_prints_one_line_and_exits_2(tmp_path):
    code = ("import sys; from colonmatch.cli import main; "
            f"sys.argv = ['colonmatch', 'ctc', {str(tmp_path / 'missing.nii.gz')!r}, '--out', "
            f"{str(tmp_path / 'o')!r}]; main()")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, encoding="utf-8", errors="replace", timeout=120)
    # Every command module is imported here (main registers them all): a broken import fails.
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "missing.nii.gz" in lines[0] and "CT not found" in lines[0]

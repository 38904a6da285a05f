"""`colonmatch score`: bad input ends with one message and writes nothing."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from colonmatch.cli import _register, app
from colonmatch.errors import InputError
from colonmatch.scoring import score_to_dir

_register()


def _write_cloud(path, points):
    import open3d as o3d

    o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(np.asarray(points, float))))


def test_ctc_folder_without_patches(tmp_path):
    _write_cloud(tmp_path / "cloud.ply", np.random.default_rng(0).normal(size=(100, 3)))
    (tmp_path / "ctc").mkdir()
    with pytest.raises(InputError, match="patches"):
        score_to_dir(tmp_path / "cloud.ply", tmp_path / "ctc", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_cli_reports_a_collinear_cloud_and_writes_nothing(tmp_path, monkeypatch, capsys):
    """A valid CTC folder, so the cloud is what fails: one line naming it, exit 2, no output."""
    import sys

    from colonmatch.cli import main
    from colonmatch.ctc import write_patches
    from tests.fixtures.synthetic.colon import extract_patches, synthetic_colon

    ctc = tmp_path / "ctc"
    ctc.mkdir()
    write_patches(ctc, extract_patches(synthetic_colon(3, length_mm=60.0, n_polyps=1), n_patches=3))
    line = tmp_path / "line.ply"
    _write_cloud(line, np.outer(np.arange(30.0), [1, 0, 0]))
    monkeypatch.setattr(sys, "argv", ["colonmatch", "score", str(line), str(ctc),
                                      "--out", str(tmp_path / "out")])
    with pytest.raises(SystemExit) as exit_:
        main()
    assert exit_.value.code == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and str(line) in err[0] and "collinear" in err[0], err
    assert not (tmp_path / "out").exists()


def test_cli_unknown_method(tmp_path):
    r = CliRunner().invoke(app, ["score", "a.ply", "b", "--out", str(tmp_path / "o"),
                                 "--method", "nope"])
    assert r.exit_code != 0
    assert isinstance(r.exception, InputError) and "matcher" in str(r.exception)


def test_score_command_end_to_end(tmp_path):
    """A CTC folder as `colonmatch ctc` writes it (write_patches, colon.ply) and a cloud file."""
    import json

    import open3d as o3d

    from colonmatch.ctc import PatchSet, write_patches
    from tests.fixtures.synthetic.colon import cut_oc_view, extract_patches, synthetic_colon

    colon = synthetic_colon(3, length_mm=110.0, n_polyps=2)
    sp = extract_patches(colon, n_patches=30, radius_mm=15.0)
    ctc = tmp_path / "ctc"
    ctc.mkdir()
    write_patches(ctc, PatchSet(sp.centers_mm, sp.normals, sp.labels, sp.polyp_ids, sp.offsets,
                                sp.points_mm, sp.all_point_normals, sp.radius_mm, "{}"))
    o3d.io.write_triangle_mesh(str(ctc / "colon.ply"), colon.mesh)
    view = cut_oc_view(colon.mesh, colon.polyp_centers[0], colon.polyp_normals[0], seed=5,
                       n_points=600)
    _write_cloud(tmp_path / "cloud.ply", view.points)
    r = CliRunner().invoke(app, ["score", str(tmp_path / "cloud.ply"), str(ctc), "--out",
                                 str(tmp_path / "out"), "--method", "cpd"])
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["methods"]["cpd"]["which_polyp"]["polyp_id"] == 0
    r2 = CliRunner().invoke(app, ["score", str(tmp_path / "cloud.ply"), str(ctc), "--out",
                                  str(tmp_path / "out"), "--method", "cpd"])
    assert r2.exit_code != 0                      # exists, no --overwrite

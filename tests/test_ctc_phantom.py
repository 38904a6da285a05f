"""The CTC stage's targets on a generated `paper` phantom (slow: makes the phantom first)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def paper_case(tmp_path_factory):
    phantom = pytest.importorskip("colonmatch.phantom")
    case = tmp_path_factory.mktemp("paper") / "case"
    # The CT does not depend on the video: a small, short one keeps the test quick.
    phantom.make_phantom(case, seed=0, preset="paper", progress=False, width=320, height=90, n_frames=4)
    return case


def test_paper_phantom_done_when(paper_case, tmp_path):
    import open3d as o3d
    from typer.testing import CliRunner

    from colonmatch.cli import app
    from colonmatch.cli import ctc as _  # noqa: F401
    from colonmatch.ctc import load_patches

    out = tmp_path / "ctc"
    args = ["ctc", str(paper_case / "ct.nii.gz"), "--out", str(out), "--annotations",
            str(paper_case / "truth.json")]
    res = CliRunner().invoke(app, args if len(app.registered_commands) > 1 else args[1:])
    assert res.exit_code == 0, res.output
    ps = load_patches(out)
    truth = json.loads((paper_case / "truth.json").read_text())
    assert len(ps) == 370
    polyp = np.flatnonzero(ps.labels == "polyp")
    assert len(polyp) == len(truth["polyps"]) == 2
    for p in truth["polyps"]:
        (k,) = np.flatnonzero(ps.polyp_ids == p["id"])
        assert ps.labels[k] == "polyp"
        assert np.linalg.norm(ps.centers_mm[k] - np.asarray(p["base_center"])) < 2.0
        # The patch holds the polyp's apex (the wall it grows from) ...
        assert np.min(np.linalg.norm(ps.points(k) - np.asarray(p["apex"]), axis=1)) < 2.0
        # ... and is centred on the polyp: its points' centroid lies on the polyp's axis (a
        # patch grown from the wall point nearest the base centre, on the flank, was 3.3 mm off).
        off = ps.points(k).mean(0) - np.asarray(p["base_center"])
        n = np.asarray(p["normal"])
        assert np.linalg.norm(off - (off @ n) * n) < 1.0
    true_wall = o3d.io.read_triangle_mesh(str(paper_case / "phantom.stl"))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(true_wall))
    mesh = o3d.io.read_triangle_mesh(str(out / "colon.ply"))
    d = scene.compute_distance(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32))).numpy()
    assert np.median(d) < 0.1 and np.percentile(d, 95) < 0.3
    d = scene.compute_distance(o3d.core.Tensor(ps.points_mm)).numpy()
    assert np.median(d) < 0.1 and np.percentile(d, 95) < 0.3
    # Evenness of the centres over the wall.
    from scipy.spatial import cKDTree

    nn = cKDTree(ps.centers_mm).query(ps.centers_mm, k=2)[0][:, 1]
    assert nn.std() / nn.mean() < 0.25
    assert set(ps.labels.tolist()) == {"polyp", "fold", "wall"}

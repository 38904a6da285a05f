"""A researcher's own case, end to end, as the README's "Your own CT and video" runs it.

The case is built the way a user's would be (``tests.fixtures.user_case``): the phantom's video
re-encoded inside a scope processor's black frame with burnt-in text, an EM sensor's poses at
100 Hz in metres with timestamps and a hand-eye transform, one DICOM folder holding a supine
and a prone series, the polyps as a 3D Slicer point list (RAS), and no ground truth in the
folder. It runs through the step commands and through ``run``; both find the polyp, and the
files Slicer opens load back in the right frame.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.test_exports import read_vtp

pytestmark = pytest.mark.slow


def cm(*args, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "colonmatch", *map(str, args)],
                       capture_output=True, text=True, encoding="utf-8", timeout=900)
    if check:
        assert r.returncode == 0, r.stderr[-3000:]
    return r


@pytest.fixture(scope="module")
def user_case(sweep_case, tmp_path_factory):
    from tests.fixtures.user_case import make_user_case

    root = tmp_path_factory.mktemp("user")
    truth = json.loads(make_user_case(sweep_case, root / "case").read_text(encoding="utf-8"))
    return root / "case", truth


def _supine_uid(case: Path) -> str:
    listing = cm("ctc", case / "ct_dicom", "--list-series").stdout
    return re.search(r"(\S+) number \d+ CT \"CTC supine\"", listing).group(1)


def _pose_options(case: Path) -> list:
    return ["--poses", case / "em_tracker.txt", "--poses-units", "m",
            "--T-sensor-cam", case / "T_sensor_cam.txt"]


def test_two_series_need_a_choice(user_case, tmp_path):
    case, _ = user_case
    r = cm("ctc", case / "ct_dicom", "--out", tmp_path / "ctc", check=False)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1
    assert "CTC supine" in r.stderr and "CTC prone" in r.stderr and "--series" in r.stderr
    assert not (tmp_path / "ctc").exists()


def test_step_commands_find_the_polyp(user_case, sweep_case, tmp_path):
    from colonmatch.io.trajectory import read_tum

    case, truth = user_case
    res = tmp_path / "res"
    cm("ctc", case / "ct_dicom", "--series", _supine_uid(case), "--out", res / "ctc",
       "--annotations", case / "polyps.mrk.json")
    out = cm("reconstruct", case / "video.mp4", "--intrinsics", case / "intrinsics.json",
             *_pose_options(case), "--out", res / "recon").stdout
    assert "poses interpolated" in out
    # The EM poses, interpolated from 100 Hz to the frames and carried through the hand-eye
    # transform, are the camera's true poses.
    _, T_est = read_tum(res / "recon" / "poses.txt")
    _, T_true = read_tum(sweep_case / "trajectory_gt.txt")
    position_error_mm = np.linalg.norm(T_est[:, :3, 3] - T_true[:, :3, 3], axis=1)
    R = np.einsum("nji,njk->nik", T_est[:, :3, :3], T_true[:, :3, :3])
    angle_deg = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    print(f"EM poses at the frames: position error max {position_error_mm.max():.3f} mm, "
          f"median {np.median(position_error_mm):.3f} mm; rotation max {angle_deg.max():.2f} deg")
    assert position_error_mm.max() < 0.1, position_error_mm.max()      # measured 0.047
    # The scope's frame and the burnt-in clock are masked, the wall is not.
    record = json.loads((res / "recon" / "reconstruction.json").read_text(encoding="utf-8"))
    assert record["mask"]["method"] == "detected"
    assert 0.25 < record["mask"]["border_fraction"] < 0.5
    assert record["mask"]["overlay_fraction"] > 0.001
    cm("crop", res / "recon", "--out", res / "crop", "--ctc", res / "ctc")
    cm("score", res / "crop" / "cloud.ply", res / "ctc", "--out", res / "score", "--metric",
       "--cameras", res / "recon" / "poses.txt", "--method", "matcher", "--method", "cpd")
    summary = json.loads((res / "score" / "summary.json").read_text(encoding="utf-8"))
    assert summary["methods"]["matcher"]["verdict"]["polyp_id"] == truth["target_polyp_id"]


def test_run_finds_the_polyp_and_slicer_reads_the_results(user_case, tmp_path):
    import SimpleITK as sitk

    from colonmatch.io.markups import read_markups
    from colonmatch.io.ply import read_ply

    case, truth = user_case
    res = tmp_path / "run"
    out = cm("run", case, "--out", res, "--series", _supine_uid(case), *_pose_options(case),
             "--method", "matcher", "--method", "cpd").stdout
    target = truth["target_polyp_id"]
    assert re.search(rf"^matcher\s+polyp {target} ", out, re.MULTILINE), out
    report = (res / "report.md").read_text(encoding="utf-8")
    assert "None" not in report and "confidence" in report
    # What Slicer and ParaView open, in CT physical LPS mm.
    slicer = res / "score" / "slicer"
    T = np.asarray(json.loads((slicer / "transform_matcher.json").read_text(
        encoding="utf-8"))["T_ct_oc"])
    cloud_oc = read_ply(res / "crop" / "cloud.ply").points
    cloud_ct = read_ply(slicer / "oc_cloud_matcher.ply").points
    assert np.allclose(cloud_ct, cloud_oc @ T[:3, :3].T + T[:3, 3], atol=1e-3)
    # The registered OC cloud lies on the CT wall near the true polyp.
    apex = np.asarray(next(p["apex"] for p in truth["polyps"] if p["id"] == target))
    assert np.linalg.norm(np.median(cloud_ct, axis=0) - apex) < 15.0
    tfm = sitk.ReadTransform(str(slicer / "transform_matcher.tfm"))
    p = cloud_oc[0]
    mapped = [np.asarray(tfm.TransformPoint(tuple(map(float, p)))),
              np.asarray(tfm.GetInverse().TransformPoint(tuple(map(float, p))))]
    assert min(np.linalg.norm(m - cloud_ct[0]) for m in mapped) < 1e-3
    vtp = read_vtp(slicer / "colon_sigma.vtp")
    piece = vtp["root"].find("PolyData/Piece")
    names = [a.get("Name") for a in piece.find("PointData")]
    assert any("matcher" in n for n in names) and any("cpd" in n for n in names)
    mesh = read_ply(res / "ctc" / "colon.ply")
    assert int(piece.get("NumberOfPoints")) == len(mesh.points)
    assert np.allclose(vtp["arrays"]["Points"] if "Points" in vtp["arrays"]
                       else next(a for a in vtp["arrays"].values() if a.shape[1:] == (3,)),
                       mesh.points, atol=1e-4)
    points = read_markups(slicer / "candidates_matcher.mrk.json")
    centers = np.loadtxt(res / "ctc" / "patches.csv", delimiter=",", skiprows=1,
                         usecols=(1, 2, 3))
    assert np.allclose(points[0][1], centers[summary_best(res, "matcher")], atol=1e-3)


def summary_best(res: Path, method: str) -> int:
    s = json.loads((res / "score" / "summary.json").read_text(encoding="utf-8"))
    return int(s["methods"][method]["best_patch"]["patch_id"])

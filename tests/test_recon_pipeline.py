"""`reconstruct` end to end on ray-cast renders with known poses, the CLI, the error paths."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics, write_intrinsics
from colonmatch.io.trajectory import read_tum, write_tum
from colonmatch.recon import ReconSettings, SweepSettings, reconstruct
from colonmatch.recon.frames import FrameSettings
from colonmatch.transforms import look_at
from tests.fixtures.synthetic.scenes import bumpy_scene

W, H = 160, 96
KI = Intrinsics(width=W, height=H, fx=100.0, fy=100.0, cx=(W - 1) / 2, cy=(H - 1) / 2)
PROGRESSIVE = FrameSettings(upper_field=False, scale=(1.0, 1.0))
# The paper's variance cost: these renders' light does not move (gain 1, no vignette).
SETTINGS = ReconSettings(frames=PROGRESSIVE,
                         sweep=SweepSettings(n_views=8, n_planes=48, cost="variance"), ref_stride=3)


def sweep_poses(n: int) -> np.ndarray:
    return np.stack([look_at(np.array([-3 + 6 * i / (n - 1), 0.4 * np.sin(i / 2), -1 + 0.1 * i]),
                             np.array([0.0, 0.0, 30.0]), np.array([0.0, -1.0, 0.0]))
                     for i in range(n)])


@pytest.fixture(scope="module")
def case():
    scene = bumpy_scene(seed=0, distance_mm=30.0)
    T = sweep_poses(10)
    frames = np.stack([scene.render(KI.K, Ti, (W, H)) for Ti in T])
    mesh = o3d.t.geometry.RaycastingScene()
    mesh.add_triangles(o3d.core.Tensor(scene.vertices.astype(np.float32)),
                       o3d.core.Tensor(scene.triangles.astype(np.uint32)))
    return frames, T, mesh


def _wall_distance(mesh, P):
    return mesh.compute_distance(o3d.core.Tensor(P.astype(np.float32))).numpy()


def test_reconstruct_with_given_poses(case, tmp_path):
    frames, T, mesh = case
    out = tmp_path / "rec"
    res = reconstruct(frames, KI, out, poses=T, settings=SETTINGS)
    d = _wall_distance(mesh, np.asarray(res.cloud.points))
    assert len(d) > 2000
    assert np.median(d) < 0.2 and np.percentile(d, 90) < 0.8
    assert res.cloud.has_normals()
    assert sorted(p.name for p in out.iterdir()) == [".colonmatch", "cloud.ply", "depth", "poses.txt",
                                                    "reconstruction.json"]
    assert sorted(p.name for p in (out / "depth").iterdir()) == [
        f"{i:06d}.npy" for i in (0, 3, 6, 9)]
    dmap = np.load(out / "depth" / "000003.npy")
    assert dmap.dtype == np.float32 and dmap.shape == (H, W)
    _, T_read = read_tum(out / "poses.txt")
    np.testing.assert_allclose(T_read, T, atol=1e-6)
    info = json.loads((out / "reconstruction.json").read_text())
    assert info["settings"]["sweep"]["n_views"] == 8 and "plane_sweep" in info["timings_s"]
    near, far = info["depth_range"]
    assert near < 27 and 38 < far < 80  # estimated from KLT points triangulated with the poses
    assert len(o3d.io.read_point_cloud(str(out / "cloud.ply")).points) == len(d)


def test_cli_reconstruct(case, tmp_path):
    import typer
    from typer.testing import CliRunner

    from colonmatch.cli.reconstruct import reconstruct_cmd

    # A fresh two-command app: the command as the CLI registers it, whatever else is there.
    app = typer.Typer()
    app.command("reconstruct")(reconstruct_cmd)
    app.command("noop")(lambda: None)

    frames, T, _ = case
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i:06d}.png"), f)
    write_intrinsics(tmp_path / "K.json", KI)
    write_tum(tmp_path / "traj.txt", np.arange(len(T)) / 25.0, T)
    args = ["reconstruct", str(folder), "--intrinsics", str(tmp_path / "K.json"), "--poses",
            str(tmp_path / "traj.txt"), "--out", str(tmp_path / "rec"), "--views", "6",
            "--planes", "32", "--depth-range", "20", "50", "--cost", "zncc", "--stride", "4"]
    # --progressive would halve the frames; these are already the processed size.
    result = CliRunner().invoke(app, args + ["--progressive"])
    assert result.exit_code == 0, result.output
    assert "points from 3 depth maps" in result.output
    info = json.loads((tmp_path / "rec" / "reconstruction.json").read_text())
    assert info["settings"]["sweep"]["cost"] == "zncc"
    assert info["depth_range"] == [20.0, 50.0]
    assert (info["source"], info["poses"]) == ("../frames", "../traj.txt")   # not absolute
    again = CliRunner().invoke(app, args)
    assert isinstance(again.exception, InputError) and "not empty" in str(again.exception)


@pytest.mark.parametrize("problem", ["single", "rotation", "black", "saturated", "size",
                                     "n_poses"])
def test_bad_input_gives_one_error_and_no_output(case, tmp_path, problem):
    frames, T, _ = case
    frames = frames.copy()
    k, poses = KI, T
    if problem == "single":
        frames, poses, match = frames[:1], T[:1], "at least 2 frames"
    elif problem == "rotation":
        poses = np.stack([look_at(np.zeros(3), np.array([np.sin(a), 0.0, 30.0]),
                                  np.array([0.0, -1.0, 0.0])) for a in np.linspace(-3, 3, 10)])
        match = "do not translate"
    elif problem == "black":
        frames[4] = 0
        match = "frame 4 is black"
    elif problem == "saturated":
        frames[2] = 255
        match = "frame 2 is saturated"
    elif problem == "size":
        k = Intrinsics(width=2 * W, height=2 * H, fx=200.0, fy=200.0, cx=W, cy=H)
        match = "intrinsics are for 320×192"
    else:
        poses, match = T[:5], "5 poses for 10 frames"
    out = tmp_path / "rec"
    with pytest.raises(InputError, match=match):
        reconstruct(frames, k, out, poses=poses, settings=SETTINGS)
    assert not out.exists()
    assert list(Path(tmp_path).iterdir()) == []

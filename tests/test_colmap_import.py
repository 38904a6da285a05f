"""COLMAP models as pose input: poses, intrinsics, frame matching, missing frames."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from colonmatch.errors import InputError
from colonmatch.io.colmap import camera_intrinsics, frames_of_images, read_colmap_model
from colonmatch.io.poses import PoseSource, poses_for_frames
from colonmatch.transforms import R_to_quat, look_at


def sweep(n: int) -> np.ndarray:
    """T_world_cam of a smooth sweep (mm), n frames."""
    s = np.arange(n) / 30
    return np.stack([look_at(np.array([5 * np.cos(np.pi * t), 5 * np.sin(np.pi * t), 10 * t]),
                             np.array([0.0, 0.0, 10 * t + 30]), np.array([0.0, -1.0, 0.0]))
                     for t in s])


def write_model(folder, names, T_world_cam, cameras=((1, "PINHOLE", 640, 480,
                                                      (500.0, 510.0, 320.0, 240.0)),),
                cam_ids=None, points_lines=True):
    """A text model as COLMAP writes it: images.txt holds T_cam_world, QW QX QY QZ first."""
    folder.mkdir(parents=True, exist_ok=True)
    lines = ["# Camera list with one line of data per camera:",
             "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    lines += [f"{c} {m} {w} {h} " + " ".join(f"{p:.17g}" for p in params)
              for c, m, w, h, params in cameras]
    (folder / "cameras.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    for i, (name, T) in enumerate(zip(names, T_world_cam, strict=True)):
        T_cw = np.linalg.inv(T)
        x, y, z, w = R_to_quat(T_cw[:3, :3])
        vals = [w, x, y, z, *T_cw[:3, 3]]
        cam = 1 if cam_ids is None else cam_ids[i]
        lines.append(f"{i + 1} " + " ".join(f"{v:.17g}" for v in vals) + f" {cam} {name}")
        if points_lines:
            lines.append("" if i % 2 else "12.5 40.25 -1 100.0 20.0 7")
    (folder / "images.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    return folder


def test_text_model_reads_back_poses_and_intrinsics(tmp_path):
    T = sweep(6)
    names = [f"frames/{i:06d}.png" for i in (3, 0, 5, 1, 4, 2)]   # COLMAP's own order
    model = read_colmap_model(write_model(tmp_path / "sparse" / "0", names, T[[3, 0, 5, 1, 4, 2]]))
    assert model.names == tuple(f"frames/{i:06d}.png" for i in range(6))    # natural order
    np.testing.assert_allclose(model.T_world_cam, T, atol=1e-12)
    k = camera_intrinsics(model.cameras[1], source="cameras.txt")
    # COLMAP puts the top-left pixel's centre at (0.5, 0.5), the project at (0, 0).
    assert (k.model, k.width, k.height, k.fx, k.fy, k.cx, k.cy, k.dist) == \
        ("pinhole", 640, 480, 500.0, 510.0, 319.5, 239.5, ())
    # The same through the folder's images.txt, and through poses_for_frames.
    assert read_colmap_model(tmp_path / "sparse" / "0" / "images.txt").names == model.names
    fp = poses_for_frames(tmp_path / "sparse" / "0", None, n_frames=6)
    assert (fp.format, fp.metric, fp.how, fp.filled_frames) == ("colmap", False,
                                                                 "one per frame", ())
    np.testing.assert_allclose(fp.T_world_cam, T, atol=1e-12)
    assert fp.intrinsics == k


@pytest.mark.parametrize("model, params, expect", [
    ("SIMPLE_PINHOLE", (400.0, 320.0, 240.0), ("pinhole", 400.0, 400.0, ())),
    ("SIMPLE_RADIAL", (400.0, 320.0, 240.0, -0.1), ("opencv", 400.0, 400.0, (-0.1, 0, 0, 0))),
    ("RADIAL", (400.0, 320.0, 240.0, -0.1, 0.02),
     ("opencv", 400.0, 400.0, (-0.1, 0.02, 0, 0))),
    ("OPENCV", (400.0, 410.0, 320.0, 240.0, -0.1, 0.02, 1e-3, -2e-3),
     ("opencv", 400.0, 410.0, (-0.1, 0.02, 1e-3, -2e-3))),
    ("FULL_OPENCV", (400.0, 410.0, 320.0, 240.0, -0.1, 0.02, 1e-3, -2e-3, 0.1, 0.2, 0.3, 0.4),
     ("opencv", 400.0, 410.0, (-0.1, 0.02, 1e-3, -2e-3, 0.1, 0.2, 0.3, 0.4))),
    ("OPENCV_FISHEYE", (300.0, 301.0, 320.0, 240.0, 0.1, -0.01, 0.002, -3e-4),
     ("fisheye", 300.0, 301.0, (0.1, -0.01, 0.002, -3e-4))),
])
def test_camera_models(tmp_path, model, params, expect):
    write_model(tmp_path / "m", ["0.png", "1.png"], sweep(2),
                cameras=((7, model, 640, 480, params),), cam_ids=[7, 7])
    k = poses_for_frames(tmp_path / "m", None, n_frames=2).intrinsics
    name, fx, fy, dist = expect
    assert (k.model, k.fx, k.fy, k.cx, k.cy) == (name, fx, fy, 319.5, 239.5)
    np.testing.assert_array_equal(k.dist, dist)


def test_unsupported_camera_model_fails(tmp_path):
    write_model(tmp_path / "m", ["0.png", "1.png"], sweep(2),
                cameras=((1, "FOV", 640, 480, (400.0, 400.0, 320.0, 240.0, 0.9)),))
    with pytest.raises(InputError, match=r"camera 1: COLMAP model FOV is not supported; "
                       r"supported: SIMPLE_PINHOLE, PINHOLE, .*OPENCV_FISHEYE"):
        poses_for_frames(tmp_path / "m", None, n_frames=2)
    write_model(tmp_path / "w", ["0.png", "1.png"], sweep(2),
                cameras=((1, "PINHOLE", 640, 480, (400.0, 320.0, 240.0)),))
    with pytest.raises(InputError, match="PINHOLE takes 4 parameters, got 3"):
        poses_for_frames(tmp_path / "w", None, n_frames=2)


def test_two_cameras_give_no_intrinsics(tmp_path):
    cams = ((1, "PINHOLE", 640, 480, (500.0, 500.0, 320.0, 240.0)),
            (2, "PINHOLE", 640, 480, (501.0, 501.0, 320.0, 240.0)))
    write_model(tmp_path / "m", ["0.png", "1.png"], sweep(2), cameras=cams, cam_ids=[1, 2])
    assert poses_for_frames(tmp_path / "m", None, n_frames=2).intrinsics is None


def test_frames_by_number_one_based_and_a_missing_frame_filled(tmp_path):
    # ffmpeg's frame%04d.png starts at 1; frame 5 (frame0006.png) did not register.
    n = 12
    T = sweep(n)
    keep = [i for i in range(n) if i != 5]
    write_model(tmp_path / "m", [f"frame{i + 1:04d}.png" for i in keep], T[keep])
    times = np.arange(n) / 30
    fp = poses_for_frames(tmp_path / "m", times, n_frames=n)
    assert fp.how == "interpolated" and fp.filled_frames == (5,)
    assert fp.max_interp_gap_s == pytest.approx(2 / 30)
    np.testing.assert_allclose(fp.T_world_cam[keep], T[keep], atol=1e-12)
    # Half-way between its neighbours on a smooth sweep: close to the truth.
    assert np.linalg.norm(fp.T_world_cam[5, :3, 3] - T[5, :3, 3]) < 0.05
    np.testing.assert_allclose(fp.times_s, times)
    # Without frame times: the same, in frame index; the gap in seconds is unknown.
    fp = poses_for_frames(tmp_path / "m", None, n_frames=n)
    assert fp.filled_frames == (5,) and np.isnan(fp.max_interp_gap_s)


def test_missing_frames_that_cannot_be_filled(tmp_path):
    T = sweep(12)
    keep = [0, 1, 2, 6, 7, 8, 9, 10, 11]              # frames 3-5 missing
    write_model(tmp_path / "m", [f"{i:06d}.png" for i in keep], T[keep])
    with pytest.raises(InputError, match=r"images\.txt: frames 3-5 \(3 frames\) are not in the "
                       r"model, more than max_missing_frames \(2\)"):
        poses_for_frames(tmp_path / "m", None, n_frames=12)
    fp = poses_for_frames(PoseSource(tmp_path / "m", max_missing_frames=3), None, n_frames=12)
    assert fp.filled_frames == (3, 4, 5)
    with pytest.raises(InputError, match=r"frame 12 is not in the model and lies after the last "
                       r"registered frame .*no extrapolation"):
        poses_for_frames(tmp_path / "m", None, n_frames=13)
    # Numbered 1-11: 1-based for 11 frames, ambiguous for 12.
    write_model(tmp_path / "late", [f"{i:06d}.png" for i in range(1, 12)], T[1:])
    fp = poses_for_frames(tmp_path / "late", None, n_frames=11)
    np.testing.assert_allclose(fp.T_world_cam, T[1:], atol=1e-12)
    with pytest.raises(InputError, match="numbered 1-11 for 12 frames: cannot tell whether "
                       "frame 0 is number 0 or 1"):
        poses_for_frames(tmp_path / "late", None, n_frames=12)
    with pytest.raises(InputError, match="frame 0 is not in the model and lies before the first"):
        poses_for_frames(PoseSource(tmp_path / "late", frame_number_start=0), None, n_frames=12)
    with pytest.raises(InputError, match="numbered 1-11, counted from 2, do not fit 12 frames"):
        poses_for_frames(PoseSource(tmp_path / "late", frame_number_start=2), None, n_frames=12)


def test_frames_by_name_order_and_by_frame_names(tmp_path):
    T = sweep(4)
    names = ["left.png", "middle.png", "right.png", "end.png"]
    write_model(tmp_path / "m", names, T)
    # No numbers in the names: natural order of the names (end, left, middle, right).
    fp = poses_for_frames(tmp_path / "m", None, n_frames=4)
    np.testing.assert_allclose(fp.T_world_cam, T[[3, 0, 1, 2]], atol=1e-12)
    with pytest.raises(InputError, match="4 images for 5 frames and no frame numbers"):
        poses_for_frames(tmp_path / "m", None, n_frames=5)
    # The frames' own file names say which is which.
    fp = poses_for_frames(tmp_path / "m", None, n_frames=4, frame_names=names)
    np.testing.assert_allclose(fp.T_world_cam, T, atol=1e-12)
    # Frames of a part of the folder: the other images are left out.
    np.testing.assert_array_equal(frames_of_images(names, 2, source="m",
                                                   frame_names=names[1:3]), [-1, 0, 1, -1])
    fp = poses_for_frames(tmp_path / "m", None, n_frames=2, frame_names=names[1:3])
    np.testing.assert_allclose(fp.T_world_cam, T[1:3], atol=1e-12)
    with pytest.raises(InputError, match="none of the 4 images .* is one of the 2 frames"):
        frames_of_images(names, 2, source="m", frame_names=["a.png", "b.png"])


def test_frames_of_a_part_of_the_video(tmp_path):
    # COLMAP saw the whole video (000000.png ...); reconstruct takes its frames 10-19.
    T = sweep(30)
    write_model(tmp_path / "m", [f"{i:06d}.png" for i in range(30) if i != 14],
                np.delete(T, 14, axis=0))
    part = np.arange(10, 20)
    fp = poses_for_frames(tmp_path / "m", part / 30, n_frames=10, frame_indices=part)
    assert fp.filled_frames == (4,)
    np.testing.assert_allclose(fp.T_world_cam[[0, 1, 2, 3, 5, 6, 7, 8, 9]],
                               T[[10, 11, 12, 13, 15, 16, 17, 18, 19]], atol=1e-12)
    # 1-based names of a part are ambiguous until told.
    write_model(tmp_path / "one", [f"frame{i + 1:04d}.png" for i in range(30)], T)
    with pytest.raises(InputError, match="of a sequence: cannot tell whether frame 0 is number 0"):
        poses_for_frames(tmp_path / "one", None, n_frames=10, frame_indices=part)
    fp = poses_for_frames(PoseSource(tmp_path / "one", frame_number_start=1), None, n_frames=10,
                          frame_indices=part)
    np.testing.assert_allclose(fp.T_world_cam, T[10:20], atol=1e-12)


def test_bad_models(tmp_path):
    with pytest.raises(InputError, match="COLMAP model not found"):
        poses_for_frames(PoseSource(tmp_path / "none", format="colmap"), None, n_frames=2)
    (tmp_path / "proj" / "sparse" / "0").mkdir(parents=True)
    with pytest.raises(InputError, match="not a COLMAP model.*sparse/0"):
        poses_for_frames(tmp_path / "proj", None, n_frames=2)
    write_model(tmp_path / "one", ["0.png", "1.png", "2.png"], sweep(3), points_lines=False)
    with pytest.raises(InputError, match="line 5: an image line where the POINTS2D line of "
                       "line 4 should be"):
        read_colmap_model(tmp_path / "one")
    write_model(tmp_path / "m", ["0.png", "1.png"], sweep(2))
    for kwargs in ({"T_sensor_cam": np.eye(4)}, {"units": "m"}, {"time_offset_s": 1.0}):
        with pytest.raises(InputError, match="does not apply to a COLMAP model"):
            poses_for_frames(PoseSource(tmp_path / "m", **kwargs), None, n_frames=2)
    text = (tmp_path / "m" / "images.txt").read_text(encoding="utf-8")
    (tmp_path / "m" / "images.txt").write_text(text.replace(" 1 0.png", " 9 0.png"),
                                               encoding="utf-8")
    with pytest.raises(InputError, match="camera 9 is not in cameras.txt"):
        read_colmap_model(tmp_path / "m")


def _pycolmap_model(folder, T_world_cam, names):
    pycolmap = pytest.importorskip("pycolmap")
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera.create_from_model_name(
        1, "OPENCV", 480.0, 640, 480))
    for i, (T, name) in enumerate(zip(T_world_cam, names, strict=True)):
        T_cw = np.linalg.inv(T)
        cam_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(T_cw[:3, :3]), T_cw[:3, 3])
        rec.add_image_with_trivial_frame(pycolmap.Image(image_id=i + 1, name=name, camera_id=1),
                                         cam_from_world)
    folder.mkdir(parents=True)
    return rec


@pytest.mark.parametrize("form", ["text", "binary"])
def test_a_model_pycolmap_wrote(tmp_path, form):
    T = sweep(5)
    rec = _pycolmap_model(tmp_path / "m", T, [f"{i}.jpg" for i in range(5)])
    rec.write_text(tmp_path / "m") if form == "text" else rec.write_binary(tmp_path / "m")
    fp = poses_for_frames(tmp_path / "m", None, n_frames=5)
    np.testing.assert_allclose(fp.T_world_cam, T, atol=1e-9)
    # COLMAP's projection of a point, 0.5 px off the project's (pixel centres at 0, 0).
    X_cam = np.array([[3.0, -2.0, 40.0], [-10.0, 5.0, 25.0]])
    uv_colmap = np.asarray(rec.cameras[1].img_from_cam(X_cam))
    k = fp.intrinsics
    uv = X_cam[:, :2] / X_cam[:, 2:] * [k.fx, k.fy] + [k.cx, k.cy]
    np.testing.assert_allclose(uv, uv_colmap[:, :2] - 0.5, atol=1e-9)
    assert (tmp_path / "m" / "images.txt").exists() == (form == "text")


def test_binary_model_without_pycolmap(tmp_path, monkeypatch):
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "images.bin").write_bytes(b"\0" * 8)
    monkeypatch.setitem(sys.modules, "pycolmap", None)      # import pycolmap fails
    with pytest.raises(InputError, match=r"images\.bin: a binary COLMAP model needs pycolmap.*"
                       r"--output_type TXT"):
        read_colmap_model(tmp_path / "m")


def test_rotations_are_the_inverse_of_colmaps(tmp_path):
    """One pose by hand: COLMAP's T_cam_world turns 90° about y, the world origin 10 mm
    ahead of the camera."""
    (tmp_path / "m").mkdir()
    h = np.sqrt(0.5)
    (tmp_path / "m" / "images.txt").write_text(f"1 {h} 0 {h} 0 0 0 10 1 0.png\n\n",
                                               encoding="utf-8")
    T_wc = read_colmap_model(tmp_path / "m").T_world_cam[0]
    R_cw = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    np.testing.assert_allclose(T_wc[:3, :3], R_cw.T, atol=1e-12)
    np.testing.assert_allclose(T_wc[:3, 3], [10.0, 0.0, 0.0], atol=1e-12)   # -R_cwᵀ t
    np.testing.assert_allclose(T_wc[:3, :3] @ [0, 0, 10.0] + T_wc[:3, 3], 0.0, atol=1e-12)
    # No cameras.txt: poses, no intrinsics.
    assert poses_for_frames(tmp_path / "m", None, n_frames=1).intrinsics is None

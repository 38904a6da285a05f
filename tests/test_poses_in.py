"""Given poses: TUM interpolation to frame times, units, hand-eye, the one-per-frame rule."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from colonmatch.errors import InputError
from colonmatch.io.pose_checks import check_rigid
from colonmatch.io.poses import PoseSource, poses_for_frames, read_T_sensor_cam
from colonmatch.io.trajectory import TIME_TOL_S, interpolate_poses, write_tum
from colonmatch.transforms import look_at


def motion(t: np.ndarray) -> np.ndarray:
    """T_world_sensor of a brisk colonoscope manoeuvre: withdrawal at 10 mm/s, the tip circling
    5 mm at 0.5 Hz (18.6 mm/s) while looking 3 mm ahead, rolling ±30° at 0.7 Hz; the view
    turns at 200°/s on average, 370°/s at most."""
    def path(s):
        return np.column_stack([5 * np.cos(np.pi * s), 5 * np.sin(np.pi * s), 10 * s])
    T = np.stack([look_at(a, b, np.array([0.0, -1.0, 0.0]))
                  for a, b in zip(path(t), path(t + 0.3), strict=True)])
    roll = Rotation.from_rotvec(np.radians(30 * np.sin(2 * np.pi * 0.7 * t))[:, None]
                                * [0, 0, 1]).as_matrix()
    T[:, :3, :3] = T[:, :3, :3] @ roll
    return T


def angle_deg(R_a, R_b) -> float:
    """Angle of R_aᵀ R_b, precise near 0 (arccos of the trace is not)."""
    return float(np.degrees(Rotation.from_matrix(R_a.T @ R_b).magnitude()))


def errors(T_a, T_b):
    dp = np.linalg.norm(T_a[:, :3, 3] - T_b[:, :3, 3], axis=1)
    dr = [angle_deg(a[:3, :3], b[:3, :3]) for a, b in zip(T_a, T_b, strict=True)]
    return dp.max(), max(dr)


T100 = np.arange(0, 3.0, 0.01)           # a 100 Hz EM tracker
FRAMES = np.arange(0.005, 2.99, 1 / 30)   # 30 fps video, its clock 5 ms off the samples


def test_100hz_to_30fps_recovers_the_true_poses(tmp_path):
    # Measured: 6.2e-4 mm and 0.020° at most over the 90 frames (the chord error of lerp,
    # ≈ a·Δt²/8, and slerp's at 370°/s): far below an EM tracker's own error (~0.5-1 mm).
    write_tum(tmp_path / "em.txt", T100, motion(T100))
    fp = poses_for_frames(PoseSource(tmp_path / "em.txt", max_gap_s=0.02), FRAMES,
                          n_frames=len(FRAMES))
    assert fp.how == "interpolated" and fp.metric and fp.format == "tum"
    assert fp.T_world_cam.shape == (len(FRAMES), 4, 4)
    np.testing.assert_allclose(fp.times_s, FRAMES)
    assert fp.max_interp_gap_s == pytest.approx(0.01, abs=2e-6)
    dp, dr = errors(fp.T_world_cam, motion(FRAMES))
    print(f"100 Hz -> 30 fps: position error {dp:.2g} mm, rotation error {dr:.3f} deg at most")
    assert dp < 1e-3 and dr < 0.03, (dp, dr)
    assert dp > 1e-5            # the file's 9 digits are not the bound: interpolation is


def test_slerp_half_way_between_two_rotations():
    R0 = Rotation.from_euler("z", 10, degrees=True).as_matrix()
    R1 = Rotation.from_euler("z", 100, degrees=True).as_matrix()
    T = np.stack([np.eye(4), np.eye(4)])
    T[0, :3, :3], T[1, :3, :3] = R0, R1
    T[0, :3, 3], T[1, :3, 3] = [0, 0, 0], [4, -2, 10]
    out, gap = interpolate_poses(np.array([1.0, 2.0]), T, np.array([1.5, 1.25]), max_gap_s=1.5,
                                 source="t")
    half = Rotation.from_euler("z", 55, degrees=True).as_matrix()
    quarter = Rotation.from_euler("z", 32.5, degrees=True).as_matrix()
    np.testing.assert_allclose(out[0, :3, :3], half, atol=1e-12)
    np.testing.assert_allclose(out[1, :3, :3], quarter, atol=1e-12)
    np.testing.assert_allclose(out[0, :3, 3], [2, -1, 5], atol=1e-12)
    np.testing.assert_allclose(out[1, :3, 3], [1, -0.5, 2.5], atol=1e-12)
    np.testing.assert_allclose(gap, [1.0, 1.0])


def test_a_gap_longer_than_max_gap_names_the_frame(tmp_path):
    t = np.r_[np.arange(0, 1.0, 0.01), np.arange(1.3, 3.0, 0.01)]   # tracker lost 1.0-1.3 s
    write_tum(tmp_path / "em.txt", t, motion(t))
    with pytest.raises(InputError, match=r"em\.txt.*frame 30 at t = 1\.005000 s falls in a gap "
                       r"of 0\.3[0-9]* s between samples at 0\.990000 and 1\.300000 s.*"
                       r"maximum gap 0\.1 s"):
        poses_for_frames(PoseSource(tmp_path / "em.txt"), FRAMES, n_frames=len(FRAMES))
    # A larger max_gap_s accepts it.
    fp = poses_for_frames(PoseSource(tmp_path / "em.txt", max_gap_s=0.35), FRAMES,
                          n_frames=len(FRAMES))
    assert fp.max_interp_gap_s == pytest.approx(0.31, abs=1e-5)


def test_frames_outside_the_trajectory_and_the_time_offset(tmp_path):
    write_tum(tmp_path / "em.txt", T100 + 100.0, motion(T100))      # the sensor's clock: +100 s
    with pytest.raises(InputError, match=r"frame 0 at t = 0\.005000 s lies before the first "
                       r"sample \(samples span 100\.000000-102\.990000 s"):
        poses_for_frames(PoseSource(tmp_path / "em.txt"), FRAMES, n_frames=len(FRAMES))
    fp = poses_for_frames(PoseSource(tmp_path / "em.txt", time_offset_s=100.0), FRAMES,
                          n_frames=len(FRAMES))
    dp, dr = errors(fp.T_world_cam, motion(FRAMES))
    assert dp < 1e-3 and dr < 0.03
    late = np.r_[FRAMES, 3.5]
    with pytest.raises(InputError, match=r"frame 90 at t = 103\.500000 s lies after the last"):
        poses_for_frames(PoseSource(tmp_path / "em.txt", time_offset_s=100.0), late,
                         n_frames=len(late))


def test_metres_become_millimetres(tmp_path):
    T_m = motion(T100)
    T_m[:, :3, 3] /= 1000.0
    write_tum(tmp_path / "m.txt", T100, T_m)
    fp = poses_for_frames(PoseSource(tmp_path / "m.txt", units="m"), T100[::3],
                          n_frames=len(T100[::3]))
    # write_tum keeps 9 significant digits: ~1e-8 of 30 mm.
    np.testing.assert_allclose(fp.T_world_cam[:, :3, 3], motion(T100[::3])[:, :3, 3],
                               atol=1e-6)
    assert fp.max_interp_gap_s == 0.0         # every frame on a sample


def test_hand_eye_gives_the_camera_poses(tmp_path):
    # The camera sits 12 mm along the sensor's z and 3 mm along its x, turned 90° about z.
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    X[:3, 3] = [3.0, 0.0, 12.0]
    T_ws = motion(T100)
    write_tum(tmp_path / "em.txt", T100, T_ws)
    fp = poses_for_frames(PoseSource(tmp_path / "em.txt", T_sensor_cam=X), T100,
                          n_frames=len(T100))
    # The camera centre is the sensor-frame point (3, 0, 12) seen from the world ...
    c = np.einsum("nij,j->ni", T_ws[:, :3, :3], [3.0, 0.0, 12.0]) + T_ws[:, :3, 3]
    np.testing.assert_allclose(fp.T_world_cam[:, :3, 3], c, atol=1e-6)
    # ... and its optical axis the sensor's z, its x axis the sensor's y.
    np.testing.assert_allclose(fp.T_world_cam[:, :3, 2], T_ws[:, :3, 2], atol=1e-7)
    np.testing.assert_allclose(fp.T_world_cam[:, :3, 0], T_ws[:, :3, 1], atol=1e-7)
    # Interpolated: the sensor's pose is interpolated first, then the camera rides on it.
    fp2 = poses_for_frames(PoseSource(tmp_path / "em.txt", T_sensor_cam=X), FRAMES,
                           n_frames=len(FRAMES))
    # The sensor's rotation error (0.02°) on the 12.4 mm lever adds up to 4e-3 mm.
    dp, dr = errors(fp2.T_world_cam, motion(FRAMES) @ X)
    assert dp < 5e-3 and dr < 0.03


def test_hand_eye_files(tmp_path):
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    X[:3, 3] = [1.5, -2.0, 8.0]
    (tmp_path / "rows.txt").write_text("# T_sensor_cam\n" + "\n".join(
        " ".join(f"{v:.17g}" for v in r) for r in X) + "\n", encoding="utf-8")
    (tmp_path / "flat.txt").write_text(", ".join(f"{v:.17g}" for v in X.ravel()),
                                       encoding="utf-8")
    (tmp_path / "he.json").write_text(json.dumps({"T_sensor_cam": X.tolist()}),
                                      encoding="utf-8")
    for name in ("rows.txt", "flat.txt", "he.json"):
        np.testing.assert_allclose(read_T_sensor_cam(tmp_path / name), X, atol=1e-15)
    (tmp_path / "inv.json").write_text(json.dumps({"T_cam_sensor": X.tolist()}),
                                       encoding="utf-8")
    with pytest.raises(InputError, match=r"inv\.json.*T_sensor_cam.*invert it first"):
        read_T_sensor_cam(tmp_path / "inv.json")
    (tmp_path / "12.txt").write_text(" ".join(map(str, X[:3].ravel())), encoding="utf-8")
    with pytest.raises(InputError, match="expected 16 numbers.*got 12"):
        read_T_sensor_cam(tmp_path / "12.txt")
    (tmp_path / "tr.txt").write_text(" ".join(map(str, X.T.ravel())), encoding="utf-8")
    with pytest.raises(InputError, match="last row must be 0 0 0 1.*transposed"):
        read_T_sensor_cam(tmp_path / "tr.txt")


@pytest.mark.parametrize("bad, problem", [
    (np.diag([1.01, 1.0, 1.0, 1.0]), "not orthonormal"),                 # a scale
    (np.array([[1, 1e-4, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]), "not orthonormal"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "reflection"),
    (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0.1, 1.0]]), "last row"),
    (np.full((4, 4), np.nan), "NaN"),
    (np.eye(3), "4x4"),
])
def test_non_rigid_hand_eye_fails(bad, problem):
    with pytest.raises(InputError, match=problem):
        check_rigid(bad, source="he.txt")
    with pytest.raises(InputError, match=problem):
        PoseSource("em.txt", T_sensor_cam=bad)


def test_rigid_within_tolerance_passes():
    R = Rotation.from_euler("z", 33, degrees=True).as_matrix()
    X = np.eye(4)
    X[:3, :3] = np.round(R, 7)             # printed with 7 decimals
    check_rigid(X, source="he.txt")


def test_one_pose_per_frame_rule(tmp_path):
    n = 16
    T = motion(np.arange(n) / 30)
    video_times = np.arange(n) / 30
    # reconstruct's poses.txt: timestamps 0, 1, 2, ... are indices, not the video's seconds.
    write_tum(tmp_path / "idx.txt", np.arange(n, dtype=float), T)
    fp = poses_for_frames(tmp_path / "idx.txt", video_times, n_frames=n)
    assert fp.how == "one per frame"
    np.testing.assert_allclose(fp.T_world_cam, T, atol=1e-7)
    np.testing.assert_array_equal(fp.times_s, np.arange(n))
    # The same for frames 40-55 of a video, whose indices reconstruct wrote.
    write_tum(tmp_path / "part.txt", np.arange(40, 56, dtype=float), T)
    fp = poses_for_frames(tmp_path / "part.txt", np.arange(40, 56) / 30, n_frames=n,
                          frame_indices=np.arange(40, 56))
    assert fp.how == "one per frame"
    np.testing.assert_allclose(fp.T_world_cam, T, atol=1e-7)
    # An image folder (no times): one per frame, or an error when the counts differ.
    assert poses_for_frames(tmp_path / "idx.txt", None, n_frames=n).how == "one per frame"
    assert poses_for_frames(tmp_path / "idx.txt", np.full(n, np.nan), n_frames=n).how \
        == "one per frame"
    with pytest.raises(InputError, match=r"16 poses for 17 frames, and the frames have no times"):
        poses_for_frames(tmp_path / "idx.txt", None, n_frames=17)
    # One row per frame at other times that do not cover the video's: one per frame.
    write_tum(tmp_path / "other.txt", 1000 + np.arange(n) * 0.5, T)
    assert poses_for_frames(tmp_path / "other.txt", video_times, n_frames=n).how \
        == "one per frame"
    # One row per frame at the frame times (a phantom's trajectory_gt.txt): interpolated onto
    # the samples themselves, unchanged.
    write_tum(tmp_path / "gt.txt", video_times, T)
    fp = poses_for_frames(tmp_path / "gt.txt", video_times, n_frames=n)
    assert fp.how == "interpolated" and fp.max_interp_gap_s == 0.0
    np.testing.assert_allclose(fp.T_world_cam, T, atol=1e-7)
    np.testing.assert_allclose(fp.times_s, video_times)


def test_pose_source_settings_are_checked():
    for kwargs, name in [({"format": "csv"}, "format"), ({"units": "cm"}, "units"),
                         ({"max_gap_s": 0.0}, "max_gap_s"), ({"max_gap_s": np.inf}, "max_gap_s"),
                         ({"time_offset_s": float("nan")}, "time_offset_s"),
                         ({"max_missing_frames": -1}, "max_missing_frames")]:
        with pytest.raises(InputError, match=name):
            PoseSource("em.txt", **kwargs)
    src = PoseSource("em.txt", T_sensor_cam=np.eye(4))
    assert src.T_sensor_cam == tuple(tuple(r) for r in np.eye(4).tolist())
    assert src == PoseSource("em.txt", T_sensor_cam=np.eye(4).tolist())   # comparable, hashable
    hash(src)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 12))
def test_interpolation_at_the_sample_times_is_exact(seed, n):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.001, 0.05, n))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.normal(0, 50, (n, 3))
    order = rng.permutation(n)
    out, gap = interpolate_poses(t, T, t[order], max_gap_s=0.05, source="t")
    np.testing.assert_array_equal(out, T[order])
    np.testing.assert_array_equal(gap, 0.0)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), alpha=st.floats(0.0, 1.0))
def test_slerp_moves_along_the_geodesic(seed, alpha):
    """Endpoints are the samples; in between, the angle from the first grows as alpha x the
    whole angle and the rest is the angle to the second (one great-circle arc, the short way)."""
    R = Rotation.random(2, random_state=seed).as_matrix()
    T = np.tile(np.eye(4), (2, 1, 1))
    T[:, :3, :3] = R
    out, _ = interpolate_poses(np.array([0.0, 1.0]), T, np.array([0.0, alpha, 1.0]),
                               max_gap_s=1.0, source="t")
    np.testing.assert_allclose(out[0], T[0], atol=1e-12)
    np.testing.assert_allclose(out[2], T[1], atol=1e-12)
    # A time within TIME_TOL_S of a sample takes the sample.
    alpha = 0.0 if alpha <= TIME_TOL_S else 1.0 if alpha >= 1 - TIME_TOL_S else alpha
    total = angle_deg(R[0], R[1])
    assert total <= 180.0
    a0, a1 = angle_deg(R[0], out[1, :3, :3]), angle_deg(out[1, :3, :3], R[1])
    assert a0 == pytest.approx(alpha * total, abs=1e-9)
    assert a1 == pytest.approx((1 - alpha) * total, abs=1e-9)

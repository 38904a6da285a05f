"""Monocular tracking against ground-truth poses (after similarity alignment)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics
from colonmatch.recon.evaluate import absolute_trajectory_error, align_trajectory
from colonmatch.recon.frames import FrameSettings, prepare_frames
from colonmatch.recon.tracking import TrackingSettings, bundle_adjust, track_camera
from colonmatch.transforms import look_at, rotation_angle_deg
from tests.fixtures.synthetic.scenes import bumpy_scene

W, H = 240, 144
KI = Intrinsics(width=W, height=H, fx=150.0, fy=150.0, cx=(W - 1) / 2, cy=(H - 1) / 2)
FS = FrameSettings(upper_field=False, scale=(1.0, 1.0))


def _frames(poses, seed=0):
    scene = bumpy_scene(seed=seed, distance_mm=30.0, bump_mm=6.0)
    return prepare_frames([scene.render(KI.K, T, (W, H)) for T in poses], KI, settings=FS)


def test_tracking_recovers_the_sweep():
    n = 16
    T_gt = np.stack([look_at(np.array([-5 + 10 * i / (n - 1), 0.8 * np.sin(i / 3), -1 + 0.15 * i]),
                             np.array([0.5 * np.cos(i / 4), 0.0, 30.0]), np.array([0.0, -1.0, 0.0]))
                     for i in range(n)])
    res = track_camera(_frames(T_gt), settings=TrackingSettings(max_features=400), seed=0)
    assert res.T_world_cam.shape == (n, 4, 4)
    ate, path = absolute_trajectory_error(res.T_world_cam, T_gt)
    assert ate < 0.02 * path
    S = align_trajectory(res.T_world_cam, T_gt)
    R_align = S[:3, :3] / np.cbrt(np.linalg.det(S[:3, :3]))
    for T_est, T_true in zip(res.T_world_cam, T_gt, strict=True):
        assert rotation_angle_deg((R_align @ T_est[:3, :3]).T @ T_true[:3, :3]) < 1.0
    assert res.reprojection_rmse_px < 1.0
    assert (res.n_tracks > 30).all()


def test_pure_rotation_is_refused():
    T = np.stack([look_at(np.zeros(3), np.array([np.tan(np.radians(a)) * 30, 0.0, 30.0]),
                          np.array([0.0, -1.0, 0.0])) for a in np.linspace(-6, 6, 8)])
    with pytest.raises(InputError, match="no parallax"):
        track_camera(_frames(T), settings=TrackingSettings(max_features=300))


def test_bundle_adjustment_removes_pose_noise():
    rng = np.random.default_rng(0)
    K = KI.K
    X = rng.uniform([-10, -6, 25], [10, 6, 35], (200, 3))
    T_gt = np.stack([np.linalg.inv(look_at(np.array([i * 1.0, 0, 0]), np.array([0, 0, 30.0]),
                                           np.array([0, -1.0, 0]))) for i in range(5)])
    of, op, ouv = [], [], []
    for f, T in enumerate(T_gt):
        Xc = X @ T[:3, :3].T + T[:3, 3]
        uv = Xc[:, :2] / Xc[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
        of += [f] * len(X)
        op += list(range(len(X)))
        ouv.append(uv + rng.normal(0, 0.1, uv.shape))
    T0 = T_gt.copy()
    T0[2:, :3, 3] += rng.normal(0, 0.2, (3, 3))
    X0 = X + rng.normal(0, 0.3, X.shape)
    T1, X1 = bundle_adjust(K, T0, X0, np.array(of), np.array(op), np.concatenate(ouv),
                           np.arange(2, 5), np.arange(len(X)), max_nfev=30)
    assert np.abs(T1[2:, :3, 3] - T_gt[2:, :3, 3]).max() < 0.1  # from up to 0.5
    # From ≈ 0.48 mm to the triangulation noise (z²/(f·b)·0.1 px ≈ 0.15 mm).
    assert np.median(np.linalg.norm(X1 - X, axis=1)) < 0.2


def test_klt_follows_the_texture_not_the_moving_light():
    """The scope's light moves with the camera: a shading that stays put in the image while
    the wall moves. On gray levels it drags KLT; on the locally normalised images it does not."""
    from colonmatch.recon.frames import Frames
    from colonmatch.recon.tracking import klt_tracks
    from tests.fixtures.synthetic.scenes import random_texture

    tex = random_texture((H + 40, W + 40), seed=3, blur_px=1.5).astype(np.float32)
    shift = np.array([2.6, -1.3])                            # texture motion, pixels
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    frames = []
    for k, (dx, dy) in enumerate([(0.0, 0.0), shift]):
        M = np.array([[1.0, 0, 20 - dx], [0, 1.0, 20 - dy]])     # dst(x) = tex(x + 20 − d)
        img = cv2.warpAffine(tex, M, (W, H), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP)
        # Light spot off-centre, brighter and closer in the second frame (the tip advanced).
        spot = np.exp(-((xx - 0.35 * W) ** 2 + (yy - 0.45 * H) ** 2) / (2 * (0.3 * W) ** 2))
        shading = 0.45 + (0.55 + 0.35 * k) * spot
        frames.append(np.clip(img * shading, 0, 255).astype(np.uint8))
    fr = Frames(gray=np.stack(frames), invalid=np.zeros((2, H, W), bool), intrinsics=KI,
                source="synthetic")
    errors = {}
    for sigma in (0.0, 5.0):
        (ids0, p0), (ids1, p1) = klt_tracks(fr, TrackingSettings(max_features=300,
                                                                 normalise_px=sigma))
        common, i0, i1 = np.intersect1d(ids0, ids1, return_indices=True)
        assert len(common) > 100
        errors[sigma] = np.median(np.linalg.norm(p1[i1] - p0[i0] - shift, axis=1))
    assert errors[5.0] < 0.1
    assert errors[0.0] > 2 * errors[5.0]

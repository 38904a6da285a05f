"""Frames: video and folders, upper field + half size with matching intrinsics, undistortion,
specular masks."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics
from colonmatch.io.video import read_raw_frames
from colonmatch.recon.frames import FrameSettings, load_frames, prepare_frames, processed_intrinsics
from colonmatch.transforms import look_at
from tests.fixtures.synthetic.scenes import bumpy_scene

T0 = look_at(np.zeros(3), np.array([0.0, 0.0, 30.0]), np.array([0.0, -1.0, 0.0]))


def test_paper_configuration_field_and_half_size():
    k = Intrinsics(width=1920, height=540, fx=1000.0, fy=1000.0, cx=959.5, cy=269.5)
    kp = processed_intrinsics(k, FrameSettings())
    assert (kp.width, kp.height) == (960, 270)
    assert kp.fx == pytest.approx(500.0) and kp.fy == pytest.approx(500.0)


def test_upper_field_image_matches_its_intrinsics():
    """The upper field, resized, equals a render at the processed intrinsics."""
    w, h = 256, 160
    k = Intrinsics(width=w, height=h, fx=160.0, fy=160.0, cx=(w - 1) / 2, cy=(h - 1) / 2)
    scene = bumpy_scene(seed=1, wavelength_mm=6.0)
    full = scene.render(k.K, T0, (w, h), ss=2)
    fr = prepare_frames([full, full], k)
    kp = fr.intrinsics
    assert fr.gray.shape == (2, h // 2, w // 2)
    direct = scene.render(kp.K, T0, (kp.width, kp.height), ss=4).astype(float)
    diff = np.abs(fr.gray[0].astype(float) - direct)[4:-4, 4:-4]
    assert np.median(diff) < 2.0


def test_video_and_folder_read_alike(tmp_path):
    import imageio_ffmpeg

    rng = np.random.default_rng(0)
    frames = [cv2.GaussianBlur(rng.integers(0, 255, (64, 96, 3), dtype=np.uint8), (0, 0), 3)
              for _ in range(5)]
    writer = imageio_ffmpeg.write_frames(str(tmp_path / "v.mp4"), (96, 64), fps=25,
                                         quality=10, macro_block_size=16)
    writer.send(None)
    for f in frames:
        writer.send(np.ascontiguousarray(f[..., ::-1]))
    writer.close()
    video = read_raw_frames(tmp_path / "v.mp4")
    assert len(video) == 5 and video[0].shape == (64, 96, 3)
    assert np.abs(video[2].astype(float) - frames[2]).mean() < 6
    (tmp_path / "f").mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / "f" / f"{i:03d}.png"), f)
    folder = read_raw_frames(tmp_path / "f")
    assert all(np.array_equal(a, b) for a, b in zip(folder, frames, strict=True))
    with pytest.raises(InputError, match="not found"):
        read_raw_frames(tmp_path / "missing.mp4")


@pytest.mark.parametrize("model,dist", [("opencv", (-0.25, 0.08, 0.001, -0.001)),
                                        ("fisheye", (0.05, -0.01, 0.002, 0.0))])
def test_undistortion_restores_the_pinhole_image(model, dist):
    w, h = 200, 120
    k = Intrinsics(width=w, height=h, fx=120.0, fy=120.0, cx=99.5, cy=59.5, model=model,
                   dist=dist)
    scene = bumpy_scene(seed=2, wavelength_mm=6.0)
    pinhole = scene.render(k.K, T0, (w, h), ss=2).astype(np.float32)
    # Distort: each distorted pixel looks up its undistorted position.
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    pts = np.stack([u.ravel(), v.ravel()], 1)[:, None].astype(np.float64)
    D = np.asarray(dist)
    und = (cv2.fisheye.undistortPoints(pts, k.K, D, P=k.K) if model == "fisheye"
           else cv2.undistortPoints(pts, k.K, D, P=k.K)).reshape(h, w, 2).astype(np.float32)
    distorted = cv2.remap(pinhole, und[..., 0], und[..., 1], cv2.INTER_LINEAR)
    distorted = np.clip(distorted, 0, 255).astype(np.uint8)
    fs = FrameSettings(upper_field=False, scale=(1.0, 1.0))
    fr = prepare_frames([distorted, distorted], k, settings=fs)
    assert fr.intrinsics.model == "pinhole"
    inner = np.s_[20:-20, 30:-30]
    before = np.abs(distorted.astype(float) - pinhole)[inner].mean()
    after = np.abs(fr.gray[0].astype(float) - pinhole)[inner].mean()
    assert after < 0.35 * before


def test_specular_mask_is_thresholded_and_dilated():
    k = Intrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5)
    img = np.full((48, 64), 100, np.uint8)
    img[20, 30] = 250
    fs = FrameSettings(upper_field=False, scale=(1.0, 1.0), specular_dilate_px=2)
    fr = load_frames(np.stack([img, img]), k, settings=fs)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    assert fr.invalid[0].sum() == disc.sum()
    assert fr.invalid[0][20, 30] and fr.invalid[0][22, 30] and not fr.invalid[0][20, 33]
    high = load_frames(np.stack([img, img]), k,
                       settings=dataclasses.replace(fs, specular_threshold=251.0))
    assert not high.invalid.any()


def test_half_size_for_the_scan_and_full_size():
    k = Intrinsics(width=1920, height=1080, fx=1000.0, fy=1000.0, cx=959.5, cy=539.5)
    half = FrameSettings(scale=None)
    assert (processed_intrinsics(k, half).width, processed_intrinsics(k, half).height) == (
        960, 540)                                              # field 1920×540, half width
    prog = FrameSettings(upper_field=False, scale=None)
    assert processed_intrinsics(k, prog).fx == pytest.approx(500.0)
    assert processed_intrinsics(k, prog).height == 540
    full = FrameSettings(upper_field=True, scale=(1.0, 1.0))
    kf = processed_intrinsics(k, full)
    assert (kf.width, kf.height, kf.fy) == (1920, 540, 500.0)
    with pytest.raises(ValueError, match="detect the scan"):
        processed_intrinsics(k, FrameSettings(upper_field=None))


def test_arrays_take_a_range_of_indices_but_not_of_seconds():
    k = Intrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5)
    raw = np.stack([np.full((48, 64), 20 + 10 * i, np.uint8) for i in range(10)])
    fs = FrameSettings(upper_field=False, scale=(1.0, 1.0), start=1, end=9, step=3,
                       detect_mask=False)
    fr = prepare_frames(raw, k, settings=fs)
    assert fr.indices.tolist() == [1, 4, 7] and np.isnan(fr.times_s).all()
    assert [int(g[0, 0]) for g in fr.gray] == [30, 60, 90]
    with pytest.raises(InputError, match="no clock"):
        prepare_frames(raw, k, settings=dataclasses.replace(fs, start=0.5))
    with pytest.raises(InputError, match="at least 2 frames.*selection"):
        prepare_frames(raw, k, settings=dataclasses.replace(fs, start=8))

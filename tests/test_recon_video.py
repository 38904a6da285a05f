"""Video in, bounded: streamed frames, ranges and steps, the scope's border and overlay mask."""

from __future__ import annotations

import dataclasses
import tracemalloc
import weakref

import cv2
import numpy as np
import pytest

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics
from colonmatch.io.video import iter_raw_frames
from colonmatch.recon.frames import FrameSettings, detect_interlaced, load_frames
from colonmatch.recon.scope_mask import detect_static_mask
from colonmatch.recon.tracking import TrackingSettings, klt_tracks

FULL = FrameSettings(upper_field=False, scale=(1.0, 1.0))      # processed = raw size
W, H = 160, 112               # multiples of 16: the encoder pads otherwise


def _write_video(path, frames, fps: float) -> None:
    import imageio_ffmpeg

    h, w = frames[0].shape[:2]
    writer = imageio_ffmpeg.write_frames(str(path), (w, h), fps=fps, quality=10,
                                         macro_block_size=16)
    writer.send(None)
    for f in frames:
        writer.send(np.ascontiguousarray(np.repeat(f[..., None], 3, 2) if f.ndim == 2 else f))
    writer.close()


def _level_video(path, n: int, fps: float = 10.0):
    """Frame i is flat gray 4 + 6 i: its index can be read back from its pixels."""
    _write_video(path, [np.full((48, 64), 4 + 6 * i, np.uint8) for i in range(n)], fps)


def _index_of(img: np.ndarray) -> int:
    return int(round((float(img.mean()) - 4) / 6))


def test_range_and_step_select_the_right_frames_and_times(tmp_path):
    _level_video(tmp_path / "v.mp4", 30)
    got = list(iter_raw_frames(tmp_path / "v.mp4", start=5, end=20, step=4))
    assert [f.index for f in got] == [5, 9, 13, 17]
    assert [_index_of(f.image) for f in got] == [5, 9, 13, 17]           # the pixels agree
    np.testing.assert_allclose([f.time_s for f in got], [0.5, 0.9, 1.3, 1.7], atol=1e-6)
    assert got[0].image.shape == (48, 64, 3) and got[0].image.dtype == np.uint8
    # A float is seconds: [0.5 s, 1.0 s) at 10 fps is frames 5..9.
    secs = list(iter_raw_frames(tmp_path / "v.mp4", start=0.5, end=1.0))
    assert [f.index for f in secs] == [5, 6, 7, 8, 9]
    assert [f.index for f in iter_raw_frames(tmp_path / "v.mp4", start=27)] == [27, 28, 29]
    assert list(iter_raw_frames(tmp_path / "v.mp4", start=40)) == []


def test_a_folder_has_indices_but_no_clock(tmp_path):
    for i in range(12):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), np.full((8, 8), 10 * i, np.uint8))
    got = list(iter_raw_frames(tmp_path, start=2, end=11, step=3))
    assert [f.index for f in got] == [2, 5, 8]
    assert [int(f.image[0, 0]) for f in got] == [20, 50, 80]              # natural order
    assert all(np.isnan(f.time_s) for f in got)
    with pytest.raises(InputError, match="no clock"):
        list(iter_raw_frames(tmp_path, start=1.5))


@pytest.mark.parametrize("kw, option", [({"step": 0}, "--step"),
                                        ({"start": -1}, "--start-frame"),
                                        ({"start": -1.0}, "--start"),
                                        ({"start": 9, "end": 3}, "--end-frame"),
                                        ({"end": float("nan")}, "--end")])
def test_a_bad_range_is_named(tmp_path, kw, option):
    with pytest.raises(InputError) as err:
        FrameSettings(**kw)
    assert err.value.source == option


def test_frames_carry_the_kept_times_and_indices(tmp_path):
    _level_video(tmp_path / "v.mp4", 30)
    k = Intrinsics(width=64, height=48, fx=50.0, fy=50.0, cx=31.5, cy=23.5)
    fr = load_frames(tmp_path / "v.mp4", k,
                     settings=dataclasses.replace(FULL, start=0.3, end=3.0, step=5))
    assert fr.indices.tolist() == [3, 8, 13, 18, 23, 28]
    np.testing.assert_allclose(fr.times_s, fr.indices / 10.0, atol=1e-6)
    assert [_index_of(g) for g in fr.gray] == fr.indices.tolist()
    assert fr.has_clock and len(fr) == 6


def test_streaming_holds_one_frame_at_a_time(tmp_path):
    """The generator lets go of each frame: at most the newest two are alive."""
    _level_video(tmp_path / "v.mp4", 40)
    refs = []
    alive_max = 0
    for f in iter_raw_frames(tmp_path / "v.mp4"):
        refs.append(weakref.ref(f.image))
        del f
        alive_max = max(alive_max, sum(r() is not None for r in refs))
    assert len(refs) == 40 and alive_max <= 2


def test_memory_is_bounded_by_the_kept_frames_not_the_video(tmp_path):
    """2000 frames, every 100th kept: the peak is a few frames, not the 2000 (37 MB)."""
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (64, 2200), dtype=np.uint8), (0, 0), 2)
    frames = [tex[:, i // 2: i // 2 + 96] for i in range(2000)]
    _write_video(tmp_path / "long.mp4", frames, fps=50)
    k = Intrinsics(width=96, height=64, fx=80.0, fy=80.0, cx=47.5, cy=31.5)
    raw_frame = 96 * 64 * 3
    tracemalloc.start()
    try:
        fr = load_frames(tmp_path / "long.mp4", k, settings=dataclasses.replace(FULL, step=100))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert fr.indices.tolist() == list(range(0, 2000, 100))
    # Holding the 2000 frames would be 37 MB; the 20 kept ones, processed, are 0.12 MB.
    assert peak < 200 * raw_frame, f"peak {peak / 1e6:.1f} MB"


# ------------------------------------------------------------------ border and overlay mask

def _scope_video(path, n: int = 48):
    """A moving texture seen through a round scope (black outside a circle), with burnt-in
    gray text that does not move; returns the true border and text masks."""
    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (H + 80, W + 4 * n), dtype=np.uint8),
                           (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 40, 215, cv2.NORM_MINMAX)
    yy, xx = np.mgrid[0:H, 0:W]
    border = (xx - (W - 1) / 2) ** 2 + (yy - (H - 1) / 2) ** 2 > 54.0 ** 2
    text = np.zeros((H, W), np.uint8)
    cv2.putText(text, "ID 42", (52, 48), cv2.FONT_HERSHEY_SIMPLEX, 0.5, 255, 1, cv2.LINE_8)
    text = text > 0
    frames = []
    for i in range(n):
        f = tex[i: i + H, 3 * i: 3 * i + W].copy()     # the wall slides by (3, 1) px a frame
        f[border] = 0
        f[text] = 190
        frames.append(f)
    _write_video(path, frames, fps=25)
    return border, text


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


@pytest.fixture(scope="module")
def scope(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scope")
    border, text = _scope_video(folder / "v.mp4")
    k = Intrinsics(width=W, height=H, fx=120.0, fy=120.0, cx=(W - 1) / 2, cy=(H - 1) / 2)
    return folder, border, text, k


def test_the_detector_finds_the_border_and_the_text(scope):
    folder, border, text, k = scope
    fr = load_frames(folder / "v.mp4", k, settings=FULL)
    found_border, found_text = detect_static_mask(fr.gray[::2], FULL)
    assert _iou(found_border, border) > 0.9
    assert _iou(found_text, text) > 0.6
    # The mask, dilated, covers the text and border and little of the wall.
    assert fr.mask.method == "detected"
    assert fr.mask.invalid[text].mean() > 0.98 and fr.mask.invalid[border].mean() > 0.99
    def grown(m):
        return cv2.dilate(m.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    wall = ~grown(border) & ~grown(text)
    assert fr.mask.invalid[wall].mean() < 0.02
    assert fr.invalid[:, text].all()                 # merged into every frame's mask
    assert 0.45 < fr.mask.fraction < 0.6


def test_no_mask_without_a_border_or_overlay(scope):
    """A moving wall without border or text: nothing is masked (the phantom's case)."""
    folder, _, _, k = scope
    rng = np.random.default_rng(5)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (H + 40, W + 160), dtype=np.uint8), (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 40, 215, cv2.NORM_MINMAX)
    frames = np.stack([tex[i: i + H, 3 * i: 3 * i + W] for i in range(40)])
    fr = load_frames(frames, k, settings=FULL)
    assert fr.mask.fraction == 0.0 and not fr.invalid.any()


def test_klt_features_avoid_the_overlay(scope):
    folder, border, text, k = scope
    near_text = cv2.dilate(text.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    ts = TrackingSettings(max_features=300, min_distance_px=3)

    def on_text(settings) -> tuple[int, int]:
        fr = load_frames(folder / "v.mp4", k, settings=settings)
        pts = np.concatenate([p for _, p in klt_tracks(fr, ts)]).astype(int)   # as tracking
        return int(near_text[pts[:, 1], pts[:, 0]].sum()), len(pts)

    masked, n = on_text(FULL)
    assert n > 1000 and masked == 0
    unmasked, _ = on_text(dataclasses.replace(FULL, detect_mask=False))
    assert unmasked > 50                               # the text's corners attract KLT


def test_a_given_mask_is_used_and_a_wrong_size_is_named(scope, tmp_path):
    folder, border, text, k = scope
    png = np.full((H, W), 255, np.uint8)
    png[:20, :40] = 0
    cv2.imwrite(str(tmp_path / "mask.png"), png)
    fr = load_frames(folder / "v.mp4", k, settings=FULL, mask=tmp_path / "mask.png")
    assert fr.mask.method == "file"
    assert np.array_equal(fr.mask.invalid, png == 0)
    cv2.imwrite(str(tmp_path / "small.png"), png[:50, :50])
    with pytest.raises(InputError, match="small.png.*50×50"):
        load_frames(folder / "v.mp4", k, settings=FULL, mask=tmp_path / "small.png")


def test_off_masks_nothing(scope):
    folder, _, text, k = scope
    fr = load_frames(folder / "v.mp4", k, settings=dataclasses.replace(FULL, detect_mask=False))
    assert fr.mask.method == "off" and fr.mask.fraction == 0.0 and not fr.invalid[:, text].any()


# ------------------------------------------------------------------ interlaced or progressive

def test_combing_is_detected():
    rng = np.random.default_rng(1)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (240, 400), dtype=np.uint8), (0, 0), 2)
    progressive = [tex[:200, 4 * i: 4 * i + 320] for i in range(6)]
    interlaced = []
    for i in range(6):
        f = tex[:200, 4 * i: 4 * i + 320].copy()
        f[1::2] = tex[:200, 4 * i + 2: 4 * i + 322][1::2]      # lower field half a frame later
        interlaced.append(f)
    assert detect_interlaced(interlaced) and not detect_interlaced(progressive)


def test_auto_scan_resolves_and_is_recorded(scope):
    folder, _, _, k = scope
    fr = load_frames(folder / "v.mp4", k, settings=FrameSettings(upper_field=None, scale=None))
    assert fr.settings.upper_field is False and fr.settings.scale == (0.5, 0.5)
    assert fr.gray.shape[1:] == (H // 2, W // 2)


# ------------------------------------------------------------------ reconstruct on a window

def test_reconstruct_a_window_stamps_poses_with_video_times(tmp_path):
    import json

    from colonmatch.io.trajectory import read_tum
    from colonmatch.recon import ReconSettings, SweepSettings, reconstruct
    from colonmatch.transforms import look_at
    from tests.fixtures.synthetic.scenes import bumpy_scene

    w, h = 160, 96
    k = Intrinsics(width=w, height=h, fx=100.0, fy=100.0, cx=(w - 1) / 2, cy=(h - 1) / 2)
    scene = bumpy_scene(seed=0, distance_mm=30.0)
    T = np.stack([look_at(np.array([-3 + 0.4 * i, 0.0, -1.0]), np.array([0.0, 0.0, 30.0]),
                          np.array([0.0, -1.0, 0.0])) for i in range(16)])
    _write_video(tmp_path / "v.mp4", [scene.render(k.K, t, (w, h)) for t in T], fps=10)
    kept = list(range(2, 14, 2))
    settings = ReconSettings(frames=dataclasses.replace(FULL, start=2, end=14, step=2),
                             sweep=SweepSettings(n_views=4, n_planes=24,
                                                 depth_range=(20.0, 50.0)), ref_stride=3)
    res = reconstruct(tmp_path / "v.mp4", k, tmp_path / "rec", poses=T[kept], settings=settings)
    stamps, T_read = read_tum(tmp_path / "rec" / "poses.txt")
    np.testing.assert_allclose(stamps, np.array(kept) / 10.0, atol=1e-6)
    np.testing.assert_allclose(T_read, T[kept], atol=1e-6)
    assert res.frame_indices.tolist() == kept and len(res.cloud.points) > 500
    info = json.loads((tmp_path / "rec" / "reconstruction.json").read_text(encoding="utf-8"))
    assert info["frames"]["first_index"] == 2 and info["frames"]["last_index"] == 12
    assert info["settings"]["frames"]["start"] == 2 and info["mask"]["method"] == "detected"
    assert not (tmp_path / "rec" / "mask.png").exists()       # nothing masked


def test_cli_range_options(tmp_path, scope):
    import typer
    from typer.testing import CliRunner

    from colonmatch.cli.reconstruct import reconstruct_cmd
    from colonmatch.io.intrinsics import write_intrinsics

    app = typer.Typer()
    app.command("reconstruct")(reconstruct_cmd)
    app.command("noop")(lambda: None)
    folder, border, text, k = scope
    write_intrinsics(tmp_path / "k.json", k)
    base = ["reconstruct", str(folder / "v.mp4"), "--intrinsics", str(tmp_path / "k.json"),
            "--out", str(tmp_path / "rec")]
    both = CliRunner().invoke(app, base + ["--start", "1.0", "--start-frame", "3"])
    assert isinstance(both.exception, InputError) and both.exception.source == "--start"
    scan = CliRunner().invoke(app, base + ["--scan", "sideways"])
    assert isinstance(scan.exception, InputError) and "auto" in str(scan.exception)
    cv2.imwrite(str(tmp_path / "bad.png"), np.zeros((10, 10), np.uint8))
    bad = CliRunner().invoke(app, base + ["--mask", str(tmp_path / "bad.png"), "--progressive",
                                          "--full-size"])
    assert isinstance(bad.exception, InputError) and "bad.png" in str(bad.exception)
    assert not (tmp_path / "rec").exists()

"""reconstruction.json: one writer, one reader, typed parts that load back; records of the
previous version load; a corrupt record is an error naming the file."""

from __future__ import annotations

import dataclasses
import json

import pytest

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics
from colonmatch.recon import ReconSettings, SweepSettings
from colonmatch.recon.frames import FrameSettings
from colonmatch.recon.record import (
    FramesRecord,
    MaskRecord,
    PoseInputRecord,
    ReconRecord,
    load_recon_record,
    load_recon_settings,
    write_recon_record,
)

K = Intrinsics(960, 270, 500.0, 250.0, 479.5, 134.5)
SETTINGS = ReconSettings(frames=FrameSettings(start=12.5, end=300, step=2),
                         sweep=SweepSettings(n_views=8, cost="variance"), ref_stride=3)
RECORD = ReconRecord(source="video.mp4", poses="tracked", intrinsics=K,
                     depth_range=(8.2, 90.8), reference_frames=(0, 4, 8), n_points=1234,
                     voxel_size=0.25, settings=SETTINGS, timings_s={"fusion": 1.5},
                     frames=FramesRecord(n=9, first_index=313, last_index=329,
                                         first_time_s=12.52, last_time_s=13.16,
                                         scan="interlaced", scan_detected=False,
                                         size=(960, 270)),
                     mask=MaskRecord(method="detected", fraction=0.2, border_fraction=0.15,
                                     overlay_fraction=0.01, n_samples=9, png="mask.png"),
                     pose_input=PoseInputRecord(how="tracked"))


def test_round_trip(tmp_path):
    write_recon_record(tmp_path, RECORD)
    back = load_recon_record(tmp_path)
    assert back == RECORD and back.tracked
    assert isinstance(back.settings, ReconSettings) and back.settings.frames.start == 12.5
    assert load_recon_settings(tmp_path) == SETTINGS
    assert load_recon_settings(tmp_path / "reconstruction.json") == SETTINGS


def _old_record(**parts) -> dict:
    """A record as the previous version wrote it: settings through asdict and JSON, the
    frames, mask and pose input as plain objects (keys left out where it left them out)."""
    return {"source": "../frames", "poses": "../traj.txt", "intrinsics": K.to_json(),
            "depth_range": [3.6, 13.3], "reference_frames": [0, 3, 6, 9], "n_points": 3164,
            "voxel_size": 0.0378,
            "settings": json.loads(json.dumps(dataclasses.asdict(SETTINGS), default=str)),
            "timings_s": {"frames": 0.1}, **parts}


def test_a_record_of_the_previous_version_loads(tmp_path):
    old = _old_record(
        frames={"n": 12, "first_index": 0, "last_index": 11, "first_time_s": None,
                "last_time_s": None, "scan": "progressive", "scan_detected": False,
                "size": [160, 96]},
        mask={"method": "detected", "fraction": 0.17, "border_fraction": 0.13,
              "overlay_fraction": 0.0, "n_samples": 12, "png": "mask.png"},
        pose_input={"how": "one per frame", "format": "tum", "metric": True,
                    "max_interp_gap_s": 0.0, "filled_frames": []})
    (tmp_path / "reconstruction.json").write_text(json.dumps(old), encoding="utf-8")
    rec = load_recon_record(tmp_path)
    assert rec.settings == SETTINGS
    assert rec.frames.size == (160, 96) and rec.frames.scan == "progressive"
    assert rec.mask.png == "mask.png" and rec.mask.file is None
    assert rec.pose_input == PoseInputRecord(how="one per frame", format="tum", metric=True,
                                             max_interp_gap_s=0.0)
    given = _old_record(mask={"method": "given frames"}, pose_input={"how": "tracked",
                                                                     "metric": False})
    (tmp_path / "reconstruction.json").write_text(json.dumps(given), encoding="utf-8")
    rec = load_recon_record(tmp_path)
    assert rec.mask == MaskRecord(method="given frames") and rec.pose_input.how == "tracked"


@pytest.mark.parametrize("empty", [None, {}])
def test_a_record_without_frames_mask_or_pose_input_loads(tmp_path, empty):
    old = _old_record() if empty is None else _old_record(frames={}, mask={}, pose_input={})
    (tmp_path / "reconstruction.json").write_text(json.dumps(old), encoding="utf-8")
    rec = load_recon_record(tmp_path)
    assert (rec.frames, rec.mask, rec.pose_input) == (None, None, None)
    assert rec.settings == SETTINGS


def test_settings_an_old_record_lacks_take_their_defaults(tmp_path):
    old = _old_record()
    del old["settings"]["frames"]["detect_mask"], old["settings"]["seed"]
    (tmp_path / "reconstruction.json").write_text(json.dumps(old), encoding="utf-8")
    assert load_recon_record(tmp_path).settings == SETTINGS


@pytest.mark.parametrize("text, message", [
    ("{", "corrupt JSON"),
    ('{"source": "v"}', "not a reconstruction record"),
    ('{"intrinsics": 3}', "intrinsics"),
])
def test_corrupt_record_is_named(tmp_path, text, message):
    (tmp_path / "reconstruction.json").write_text(text)
    with pytest.raises(InputError, match=f"reconstruction.json.*{message}"):
        load_recon_record(tmp_path)


def test_an_unknown_setting_is_named(tmp_path):
    old = _old_record()
    old["settings"]["sweep"]["n_plane"] = 24
    (tmp_path / "reconstruction.json").write_text(json.dumps(old), encoding="utf-8")
    with pytest.raises(InputError, match="reconstruction.json.*n_plane"):
        load_recon_record(tmp_path)


def test_missing_record(tmp_path):
    with pytest.raises(InputError, match="not a reconstruction folder"):
        load_recon_record(tmp_path)
    with pytest.raises(InputError, match="missing"):
        load_recon_settings(tmp_path)

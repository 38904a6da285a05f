"""reconstruction.json: one writer, one reader; a corrupt record is an error naming the file."""

from __future__ import annotations

import pytest

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics
from colonmatch.recon.record import ReconRecord, load_recon_record, write_recon_record

RECORD = ReconRecord(source="video.mp4", poses="tracked",
                     intrinsics=Intrinsics(960, 270, 500.0, 250.0, 479.5, 134.5),
                     depth_range=(8.2, 90.8), reference_frames=(0, 4, 8), n_points=1234,
                     voxel_size=0.25, settings={"ref_stride": 4}, timings_s={"fusion": 1.5})


def test_round_trip(tmp_path):
    write_recon_record(tmp_path, RECORD)
    back = load_recon_record(tmp_path)
    assert back == RECORD and back.tracked


@pytest.mark.parametrize("text, message", [
    ("{", "corrupt JSON"),
    ('{"source": "v"}', "not a reconstruction record"),
    ('{"intrinsics": 3}', "intrinsics"),
])
def test_corrupt_record_is_named(tmp_path, text, message):
    (tmp_path / "reconstruction.json").write_text(text)
    with pytest.raises(InputError, match=f"reconstruction.json.*{message}"):
        load_recon_record(tmp_path)


def test_missing_record(tmp_path):
    with pytest.raises(InputError, match="not a reconstruction folder"):
        load_recon_record(tmp_path)

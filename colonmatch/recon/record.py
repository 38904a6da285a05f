"""``reconstruction.json``: what `reconstruct` did, written and read only here (docs/formats.md)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics, intrinsics_from_json

RECORD_FILE = "reconstruction.json"


@dataclasses.dataclass(frozen=True)
class ReconRecord:
    """Paths are named by :func:`colonmatch.io.paths.recorded_path` from the reconstruction
    folder (absolute only when asked for): read them with :meth:`path`.

    Attributes:
        source: the frames' source (video file or image folder), or ``frames`` when they
            were given as arrays.
        poses: ``tracked``, ``given`` (arrays) or the TUM file the poses came from.
        intrinsics: the processed frames' pinhole intrinsics (field and resize applied).
        depth_range: (near, far) of the sweep, in the poses' units.
        reference_frames: frame indices that have a depth map.
        n_points: points in cloud.ply.
        voxel_size: the fusion's voxel, in the poses' units.
        settings: the resolved ReconSettings (JSON).
        timings_s: stage → seconds.
        frames: the frames used: ``n``, ``first_index``/``last_index`` in the source,
            ``first_time_s``/``last_time_s`` (null without a clock), ``scan`` (interlaced |
            progressive), ``scan_detected``, ``size`` [w, h] processed; empty in old records.
        mask: the static mask: ``method`` (detected | file | off), ``fraction`` masked,
            ``border_fraction``, ``overlay_fraction``, ``n_samples``, ``file`` (a recorded
            path, for ``file``), ``png`` ("mask.png" or null); empty in old records.
        pose_input: how the poses met the frames: ``how`` (tracked | one per frame |
            interpolated), ``format`` (tum | colmap), ``metric``, ``max_interp_gap_s``,
            ``filled_frames``; empty in old records.
    """

    source: str
    poses: str
    intrinsics: Intrinsics
    depth_range: tuple[float, float]
    reference_frames: tuple[int, ...]
    n_points: int
    voxel_size: float
    settings: dict
    timings_s: dict
    frames: dict = dataclasses.field(default_factory=dict)
    mask: dict = dataclasses.field(default_factory=dict)
    pose_input: dict = dataclasses.field(default_factory=dict)

    @property
    def tracked(self) -> bool:
        return self.poses == "tracked"

    def path(self, name: str, folder: str | Path) -> Path | None:
        """``source`` or ``poses`` of the reconstruction in ``folder`` as a path to open (it
        may not exist: an input recorded by name alone); None for tracked or given poses."""
        from colonmatch.io.paths import resolve_recorded

        if name not in ("source", "poses"):
            raise KeyError(f"no path {name!r} in {RECORD_FILE}; valid: source, poses")
        value = getattr(self, name)
        if name == "poses" and value in ("tracked", "given"):
            return None
        return resolve_recorded(value, folder)


def write_recon_record(folder: str | Path, record: ReconRecord) -> None:
    d = dataclasses.asdict(record)
    d["intrinsics"] = record.intrinsics.to_json()
    (Path(folder) / RECORD_FILE).write_text(json.dumps(d, indent=2, default=str) + "\n", encoding="utf-8")


def load_recon_record(folder: str | Path) -> ReconRecord:
    """Read ``folder/reconstruction.json``; InputError naming it when missing or corrupt."""
    path = Path(folder) / RECORD_FILE
    if not path.is_file():
        raise InputError(path, "missing: not a reconstruction folder (run `colonmatch reconstruct`)")
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
        d["intrinsics"] = intrinsics_from_json(d["intrinsics"], source=f"{path} (intrinsics)")
        d["depth_range"] = tuple(float(v) for v in d["depth_range"])
        d["reference_frames"] = tuple(int(v) for v in d["reference_frames"])
        return ReconRecord(**d)
    except InputError:
        raise
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, f"corrupt JSON ({exc})") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"not a reconstruction record ({exc!r})") from None

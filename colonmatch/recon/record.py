"""``reconstruction.json``: what `reconstruct` did, as a typed record that loads back.

Written by :func:`colonmatch.recon.reconstruct` into every reconstruction folder
(docs/formats.md) and read only here (:func:`load_recon_record`): the inputs by name, the
processed intrinsics, the resolved :class:`ReconSettings` (from which
:func:`load_recon_settings` and ``colonmatch reconstruct --config`` run the same again), the
frames used, the static mask, how given poses met the frames, and the timings. A record
written before ``frames``, ``mask`` or ``pose_input`` existed (missing, or an empty object)
loads with None there; settings it lacks take their defaults (:mod:`colonmatch.settings`).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics, intrinsics_from_json
from colonmatch.io.poses import FramePoses
from colonmatch.recon.frames import Frames, FrameSettings
from colonmatch.recon.scope_mask import FrameMask
from colonmatch.recon.settings import ReconSettings
from colonmatch.settings import from_dict, read_json, to_dict

RECORD_FILE = "reconstruction.json"


def _rounded(t: float) -> float | None:
    """A time or gap to the microsecond; None where it is not finite (no clock)."""
    return round(float(t), 6) if np.isfinite(t) else None


@dataclasses.dataclass(frozen=True)
class FramesRecord:
    """The frames used: the selection and the scan.

    Attributes:
        n: frames kept.
        first_index, last_index: of the first and last kept frame in the source.
        first_time_s, last_time_s: their video times; None without a clock (a folder).
        scan: ``interlaced`` or ``progressive``; None when the frames came prepared.
        scan_detected: the scan was detected (``--scan auto``), not given.
        size: (width, height) of the processed frames.
    """

    n: int
    first_index: int
    last_index: int
    first_time_s: float | None
    last_time_s: float | None
    scan: str | None
    scan_detected: bool
    size: tuple[int, int]

    @classmethod
    def of(cls, frames: Frames, asked: FrameSettings) -> FramesRecord:
        """The record of ``frames``, prepared from the settings ``asked`` (before resolving)."""
        scan = None if frames.settings is None else (
            "interlaced" if frames.settings.upper_field else "progressive")
        return cls(n=len(frames), first_index=int(frames.indices[0]),
                   last_index=int(frames.indices[-1]),
                   first_time_s=_rounded(frames.times_s[0]),
                   last_time_s=_rounded(frames.times_s[-1]), scan=scan,
                   scan_detected=asked.upper_field is None and scan is not None,
                   size=(frames.intrinsics.width, frames.intrinsics.height))


@dataclasses.dataclass(frozen=True)
class MaskRecord:
    """How the static mask (the scope's border and overlay) was made and what it covers.

    Attributes:
        method: ``detected``, ``file`` (a mask image), ``off``, or ``given frames`` (the
            frames came prepared: no mask was made here).
        fraction: of the pixels, masked (dilation included).
        border_fraction, overlay_fraction: of the pixels, the dark border and the overlay
            (before the dilation).
        n_samples: frames the detection looked at.
        file: the mask image, a recorded path (:mod:`colonmatch.io.paths`), for ``file``.
        png: ``mask.png`` when the folder holds the mask, else None (nothing masked).
    """

    method: str
    fraction: float = 0.0
    border_fraction: float = 0.0
    overlay_fraction: float = 0.0
    n_samples: int = 0
    file: str | None = None
    png: str | None = None

    @classmethod
    def of(cls, mask: FrameMask | None, *, file: str | None) -> MaskRecord:
        """The record of ``mask`` (None: prepared frames), its image named ``file``."""
        if mask is None:
            return cls(method="given frames")
        return cls(method=mask.method, fraction=round(mask.fraction, 6),
                   border_fraction=round(mask.border_fraction, 6),
                   overlay_fraction=round(mask.overlay_fraction, 6), n_samples=mask.n_samples,
                   file=file, png="mask.png" if mask.invalid.any() else None)


@dataclasses.dataclass(frozen=True)
class PoseInputRecord:
    """How the poses met the frames.

    Attributes:
        how: ``tracked``, ``one per frame`` or ``interpolated``
            (:class:`colonmatch.io.poses.FramePoses`).
        format: ``tum`` or ``colmap`` for given poses, else None.
        metric: the poses are in mm (given TUM poses, arrays); False when tracked or from a
            COLMAP model (free scale).
        max_interp_gap_s: the longest interval between the two samples a frame was
            interpolated in; None when not finite or tracked.
        filled_frames: COLMAP: frames absent from the model, interpolated.
    """

    how: str
    format: str | None = None
    metric: bool = False
    max_interp_gap_s: float | None = None
    filled_frames: tuple[int, ...] = ()

    @classmethod
    def of(cls, given: FramePoses | None) -> PoseInputRecord:
        """The record of the given poses; None: tracked."""
        if given is None:
            return cls(how="tracked", metric=False)
        return cls(how=given.how, format=given.format, metric=given.metric,
                   max_interp_gap_s=_rounded(given.max_interp_gap_s),
                   filled_frames=tuple(int(i) for i in given.filled_frames))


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
        settings: the resolved settings (the scan and scale that auto settings resolved to).
        timings_s: stage → seconds.
        frames: the frames used; None in old records.
        mask: the static mask; None in old records.
        pose_input: how the poses met the frames; None in old records.
    """

    source: str
    poses: str
    intrinsics: Intrinsics
    depth_range: tuple[float, float]
    reference_frames: tuple[int, ...]
    n_points: int
    voxel_size: float
    settings: ReconSettings
    timings_s: dict[str, float]
    frames: FramesRecord | None = None
    mask: MaskRecord | None = None
    pose_input: PoseInputRecord | None = None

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
    d = to_dict(record)
    d["intrinsics"] = record.intrinsics.to_json()
    (Path(folder) / RECORD_FILE).write_text(json.dumps(d, indent=2) + "\n", encoding="utf-8")


# The typed parts of the record, read by colonmatch.settings; None where an old record has none.
_PARTS = {"frames": FramesRecord, "mask": MaskRecord, "pose_input": PoseInputRecord}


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
        d["settings"] = from_dict(ReconSettings, d["settings"], source=f"{path} (settings)")
        for key, cls in _PARTS.items():
            d[key] = from_dict(cls, d[key], source=f"{path} ({key})") if d.get(key) else None
        return ReconRecord(**d)
    except InputError:
        raise
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, f"corrupt JSON ({exc})") from None
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(path, f"not a reconstruction record ({exc!r})") from None


def load_recon_settings(path: str | Path) -> ReconSettings:
    """The :class:`ReconSettings` a reconstruction ran with, from its folder or its
    reconstruction.json: what ``reconstruct(..., settings=...)`` takes to run it again
    (``colonmatch reconstruct --config``)."""
    path = Path(path)
    if path.is_dir():
        path = path / RECORD_FILE
    return read_json(ReconSettings, path, key="settings")

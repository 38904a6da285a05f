"""Find the inputs of a case folder (DESIGN.md): CT, video or frames, intrinsics, poses, truth."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from colonmatch.errors import InputError
from colonmatch.io.ct import CT_SUFFIXES


@dataclasses.dataclass(frozen=True)
class Case:
    root: Path
    ct: Path
    frames: Path
    intrinsics: Path
    poses: Path | None          # trajectory.txt (given poses), or the ground truth when asked
    annotations: Path | None    # annotations.csv or truth.json
    truth: Path | None


def find_case(root: str | Path, *, poses: str = "auto") -> Case:
    """Locate the inputs of ``root``.

    Args:
        poses: ``auto`` (trajectory.txt when present, else track), ``track`` (ignore files),
            ``gt`` (trajectory_gt.txt, as an EM tracker with perfect accuracy would give),
            or a path to a TUM file.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "case folder not found")
    cts = [root / f"ct{s}" for s in CT_SUFFIXES] + [root / "ct_dicom", root / "ct"]
    ct = next((p for p in cts if p.exists()), None)
    if ct is None:
        raise InputError(root, "no CT in the case folder (ct.nii.gz, ct.mha, ... or ct_dicom/)")
    frames = next((p for p in (root / "video.mp4", root / "frames") if p.exists()), None)
    if frames is None:
        raise InputError(root, "no video.mp4 or frames/ in the case folder")
    intr = root / "intrinsics.json"
    if not intr.is_file():
        raise InputError(root, "no intrinsics.json in the case folder")
    truth = root / "truth.json" if (root / "truth.json").is_file() else None
    ann = root / "annotations.csv" if (root / "annotations.csv").is_file() else truth
    if poses == "auto":
        pose_file = root / "trajectory.txt" if (root / "trajectory.txt").is_file() else None
    elif poses == "track":
        pose_file = None
    elif poses == "gt":
        pose_file = root / "trajectory_gt.txt"
        if not pose_file.is_file():
            raise InputError(root, "--poses gt asked, but the case has no trajectory_gt.txt")
    else:
        pose_file = Path(poses)
        if not pose_file.is_file():
            raise InputError("--poses", f"{poses!r} is neither a pose mode (auto, track, gt) "
                             "nor a trajectory file")
    return Case(root, ct, frames, intr, pose_file, ann, truth)

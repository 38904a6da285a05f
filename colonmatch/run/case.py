"""Find the inputs of a case folder (DESIGN.md): CT, video or frames, intrinsics, poses, truth,
and optionally polyp annotations (CSV or Slicer point list) and a lumen mask."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from colonmatch.errors import InputError
from colonmatch.io.ct import CT_SUFFIXES

# Polyp annotations a case may hold: at most one of these (else truth.json stands in).
ANNOTATION_NAMES = ("annotations.csv", "annotations.mrk.json", "polyps.mrk.json")
LUMEN_MASK_STEM = "lumen_mask"      # lumen_mask.nii.gz (or .nii, .mha, .mhd, .nrrd)


@dataclasses.dataclass(frozen=True)
class Case:
    root: Path
    ct: Path
    frames: Path
    intrinsics: Path
    poses: Path | None          # trajectory.txt (given poses), or the ground truth when asked
    annotations: Path | None    # one of ANNOTATION_NAMES, or truth.json
    truth: Path | None
    series: str | None = None   # the DICOM series of ct (the caller's --series), or None
    lumen_mask: Path | None = None  # lumen_mask.nii.gz: the colon, instead of the built-in lumen
    frame_mask: Path | None = None  # frame_mask.png: the video's valid pixels (white), not detected


def find_case(root: str | Path, *, poses: str = "auto", series: str | None = None) -> Case:
    """Locate the inputs of ``root``.

    Args:
        poses: ``auto`` (trajectory.txt when present, else track), ``track`` (ignore files),
            ``gt`` (trajectory_gt.txt, as an EM tracker with perfect accuracy would give),
            or a path to a TUM file.
        series: which series of a ``ct_dicom/`` holding several (``colonmatch.io.ct.choose_series``);
            passed on as ``Case.series``, checked when the CT is read.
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
    # Ours, or OpenCV's calibration file (colonmatch.io.intrinsics reads both).
    intr = next((root / f"intrinsics{s}" for s in (".json", ".yaml", ".yml", ".xml")
                 if (root / f"intrinsics{s}").is_file()), None)
    if intr is None:
        raise InputError(root, "no intrinsics.json (or OpenCV's intrinsics.yaml/.xml) in the "
                         "case folder")
    truth = root / "truth.json" if (root / "truth.json").is_file() else None
    given = [root / n for n in ANNOTATION_NAMES if (root / n).is_file()]
    if len(given) > 1:
        raise InputError(root, f"holds {' and '.join(p.name for p in given)}: keep one set of "
                         "polyp annotations")
    ann = given[0] if given else truth
    masks = [root / f"{LUMEN_MASK_STEM}{s}" for s in CT_SUFFIXES if (root / f"{LUMEN_MASK_STEM}{s}").is_file()]
    if len(masks) > 1:
        raise InputError(root, f"holds {' and '.join(p.name for p in masks)}: keep one lumen mask")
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
        if not pose_file.exists():
            raise InputError("--poses", f"{poses!r} is neither a pose mode (auto, track, gt) "
                             "nor a trajectory file or COLMAP model")
    frame_mask = root / "frame_mask.png" if (root / "frame_mask.png").is_file() else None
    return Case(root, ct, frames, intr, pose_file, ann, truth, series=series,
                lumen_mask=masks[0] if masks else None, frame_mask=frame_mask)

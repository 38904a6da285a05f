"""The inputs of one run: a case folder (:class:`colonmatch.run.folders.CaseFolder`) with the
run's choice of poses and DICOM series."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from colonmatch.run.folders import CaseFolder

__all__ = ["Case", "find_case"]


@dataclasses.dataclass(frozen=True)
class Case(CaseFolder):
    """A case folder's inputs as one run reads them.

    Attributes:
        poses: the trajectory the run reads (:meth:`CaseFolder.pose_file`), None: tracked.
        series: the DICOM series of ``ct`` (the caller's ``--series``), or None.
    """

    poses: Path | None = None
    series: str | None = None


def find_case(root: str | Path, *, poses: str = "auto", series: str | None = None) -> Case:
    """Locate the inputs of ``root`` (:meth:`CaseFolder.find`) for a run.

    Args:
        poses: ``auto`` (trajectory.txt when present, else track), ``track`` (ignore files),
            ``gt`` (trajectory_gt.txt, as an EM tracker with perfect accuracy would give),
            or a path to a TUM file (:meth:`CaseFolder.pose_file`).
        series: which series of a ``ct_dicom/`` holding several (``colonmatch.io.dicom.choose_series``);
            passed on as ``Case.series``, checked when the CT is read.

    Raises:
        InputError: naming the missing or ambiguous input.
    """
    folder = CaseFolder.find(root)
    fields = {f.name: getattr(folder, f.name) for f in dataclasses.fields(CaseFolder)}
    return Case(**fields, poses=folder.pose_file(poses), series=series)

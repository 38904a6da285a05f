"""Settings of the whole run (:class:`RunSettings`): each stage's own dataclass, and how the
poses come in. Saved resolved in every result's ``run.json`` (:mod:`colonmatch.run.record`),
from which ``colonmatch run CASE --config OLD/run.json`` runs the same again."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

from colonmatch.ctc.settings import CTCSettings
from colonmatch.errors import InputError
from colonmatch.io.poses import PoseFormat, PoseSource, PoseUnits
from colonmatch.recon import ReconSettings
from colonmatch.recon.crop import CropSettings
from colonmatch.registration.settings import ScoreSettings

RUN_METHODS = ("matcher", "cpd", "icp-point", "icp-plane", "gicp")
POSE_MODES = ("auto", "track", "gt")            # or a TUM file (RunSettings.poses)
METRIC_SCALE = ("auto", "yes", "no")
# The command-line option of each PoseSource field a run sets (for its errors).
POSE_OPTIONS = {"format": "--poses-format", "units": "--poses-units", "T_sensor_cam": "--T-sensor-cam",
                "max_gap_s": "--max-pose-gap", "time_offset_s": "--poses-time-offset"}


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """Settings of the whole run; each stage keeps its own dataclass.

    Attributes:
        poses: ``auto`` (the case's trajectory.txt when present, else track), ``track``,
            ``gt`` (the case's trajectory_gt.txt), or a TUM file or COLMAP model. A relative
            path that is not found from the working folder is looked for in the case folder,
            as ``run.json`` names it.
        poses_format, poses_units, T_sensor_cam, poses_time_offset_s, max_pose_gap_s: how a
            given trajectory meets the frames (:class:`colonmatch.io.poses.PoseSource`
            without its path): an EM tracker's file in m at its own rate, its sensor behind
            the tip (hand-eye, 4×4, mm), its own clock (tracker clock - video clock).
        series: the DICOM series of a folder holding several.
        methods: the scoring methods.
        ctc, recon, crop, score: the stages' settings.
        metric_scale: given poses (EM tracker, SLAM with scale, ground truth) are in mm: then
            the registration keeps scale 1, which separates patches far better than a free
            scale. Tracked poses from monocular video have a free scale, so it is estimated.
            ``auto`` decides by the poses; ``yes`` / ``no`` say it.
    """

    poses: str = "auto"
    poses_format: PoseFormat = "auto"
    poses_units: PoseUnits = "mm"
    T_sensor_cam: tuple[tuple[float, ...], ...] | None = None
    poses_time_offset_s: float = 0.0
    max_pose_gap_s: float = 0.1
    series: str | None = None
    methods: tuple[str, ...] = RUN_METHODS
    ctc: CTCSettings = CTCSettings()
    recon: ReconSettings = ReconSettings()
    crop: CropSettings = CropSettings()
    score: ScoreSettings = ScoreSettings()
    metric_scale: Literal["auto", "yes", "no"] = "auto"

    def __post_init__(self) -> None:
        if not isinstance(self.poses, str) or not self.poses:
            raise InputError("--poses", f"must be a pose mode ({', '.join(POSE_MODES)}) or a "
                             f"file, got {self.poses!r}")
        self.pose_source("poses")         # the pose options, checked as a pose file will be
        if self.metric_scale not in METRIC_SCALE:
            raise InputError("metric_scale", f"unknown {self.metric_scale!r}; valid: "
                             f"{', '.join(METRIC_SCALE)}")
        if isinstance(self.methods, str) or not self.methods:
            raise InputError("--method", f"give at least one method, got {self.methods!r}")

    def pose_source(self, path: str | Path) -> PoseSource:
        """The given trajectory ``path`` read as these settings say.

        Raises:
            InputError: naming the command-line option of a bad setting.
        """
        try:
            return PoseSource(path, format=self.poses_format, units=self.poses_units,
                              T_sensor_cam=self.T_sensor_cam, time_offset_s=self.poses_time_offset_s,
                              max_gap_s=self.max_pose_gap_s)
        except InputError as exc:
            raise InputError(POSE_OPTIONS.get(exc.source, exc.source), exc.problem) from None

    def with_workers(self, workers: int | None) -> RunSettings:
        """These settings on ``workers`` threads (plane sweep and scoring): the results are
        the same bytes whatever the number (``ScoreSettings`` checks ``workers``; None: the
        machine's cores)."""
        r = dataclasses.replace
        return r(self, recon=r(self.recon, sweep=r(self.recon.sweep, threads=workers)),
                 score=r(self.score, workers=workers))


def is_metric(settings: RunSettings, *, poses_given: bool) -> bool:
    """The run's scale rule: given poses are metric unless the settings say otherwise."""
    if settings.metric_scale != "auto":
        return settings.metric_scale == "yes"
    return poses_given

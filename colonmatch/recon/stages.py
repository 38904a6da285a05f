"""The reconstruction's stateful stages, each built from the settings by a factory.

As kiss-icp's ``get_registration(config)``: :func:`get_tracker` and
:func:`get_depth_estimator` take the :class:`ReconSettings` and return a small object with
one method, so that :func:`colonmatch.recon.pipeline.reconstruct` reads as its steps and a
second tracker or depth estimator is one class here and one choice in its factory.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from colonmatch.recon.frames import Frames
from colonmatch.recon.planesweep import (
    DepthMap,
    Operands,
    SweepSettings,
    plane_sweep,
    sweep_operands,
)
from colonmatch.recon.settings import ReconSettings
from colonmatch.recon.tracking import TrackingResult, TrackingSettings, track_camera


class Tracker(Protocol):
    """Camera poses of frames without given poses."""

    def track(self, frames: Frames) -> TrackingResult: ...


class DepthEstimator(Protocol):
    """One depth map per reference frame, from the frames and their poses."""

    def depth_map(self, frames: Frames, ref: int, T_world_cam: np.ndarray,
                  depth_range: tuple[float, float]) -> DepthMap: ...


class KLTTracker:
    """The monocular tracker (:func:`colonmatch.recon.tracking.track_camera`)."""

    def __init__(self, settings: TrackingSettings, *, seed: int = 0) -> None:
        self.settings = settings
        self.seed = seed

    def track(self, frames: Frames) -> TrackingResult:
        """Poses of every frame (scale free); InputError without parallax."""
        return track_camera(frames, settings=self.settings, seed=self.seed)


class PlaneSweepDepth:
    """The plane sweep of a reference frame against its neighbouring views
    (:func:`colonmatch.recon.planesweep.plane_sweep`).

    Each frame's cost operands (ZNCC: its local normalisation) are made once and kept, not
    once per depth map the frame takes part in (a tenth of a sweep's time at 32 views): the
    state of this stage, for the frames it last saw.
    """

    def __init__(self, settings: SweepSettings) -> None:
        self.settings = settings
        self._frames: Frames | None = None
        self._operands: dict[int, Operands] = {}

    def depth_map(self, frames: Frames, ref: int, T_world_cam: np.ndarray,
                  depth_range: tuple[float, float]) -> DepthMap:
        """The depth map of frame ``ref`` (its invalid pixels NaN).

        Args:
            T_world_cam: (N, 4, 4) poses of every frame.
            depth_range: (near, far) of the sweep, in the poses' units.
        """
        if frames is not self._frames:
            self._frames, self._operands = frames, {}
        views = view_indices(ref, len(frames), self.settings.n_views)
        T_view_ref = np.stack([np.linalg.inv(T_world_cam[v]) @ T_world_cam[ref] for v in views])
        return plane_sweep(frames.gray[ref], [self._operands_of(v) for v in views],
                           frames.intrinsics.K, T_view_ref, settings=self.settings,
                           depth_range=depth_range, ref_mask=frames.invalid[ref],
                           ref_operands=self._operands_of(ref))

    def _operands_of(self, i: int) -> Operands:
        if i not in self._operands:
            self._operands[i] = sweep_operands(self._frames.gray[i], self.settings.cost,
                                               self.settings.window)
        return self._operands[i]


def view_indices(ref: int, n_frames: int, n_views: int) -> list[int]:
    """The n_views − 1 frames nearest to ``ref`` (both sides, shifted at the ends)."""
    n_other = min(n_views - 1, n_frames - 1)
    lo = max(0, min(ref - n_other // 2, n_frames - 1 - n_other))
    return [i for i in range(lo, lo + n_other + 1) if i != ref][:n_other]


def get_tracker(settings: ReconSettings) -> Tracker:
    """The tracker of ``settings`` (the KLT tracker: the only one so far)."""
    return KLTTracker(settings.tracking, seed=settings.seed)


def get_depth_estimator(settings: ReconSettings) -> DepthEstimator:
    """The depth estimator of ``settings`` (the plane sweep: the only one so far)."""
    return PlaneSweepDepth(settings.sweep)

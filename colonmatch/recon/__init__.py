"""Monocular OC reconstruction: frames, tracking, plane-sweep depth, fusion.

Entry point: :func:`reconstruct`, with its settings :class:`ReconSettings` (rerun a result
with :func:`load_recon_settings`). The stages are usable on their own: :func:`load_frames`,
:func:`track_camera`, :func:`plane_sweep`, :func:`fuse_depth_maps`; the stateful ones are
built by :func:`get_tracker` and :func:`get_depth_estimator`.
"""

from colonmatch.recon.frames import Frames, FrameSettings, load_frames
from colonmatch.recon.fusion import FusionResult, FusionSettings, fuse_depth_maps
from colonmatch.recon.pipeline import ReconResult, reconstruct
from colonmatch.recon.planesweep import DepthMap, SweepSettings, plane_sweep
from colonmatch.recon.record import ReconRecord, load_recon_record, load_recon_settings
from colonmatch.recon.settings import ReconSettings
from colonmatch.recon.stages import get_depth_estimator, get_tracker
from colonmatch.recon.tracking import TrackingResult, TrackingSettings, track_camera

__all__ = [
    "DepthMap", "FrameSettings", "Frames", "FusionResult", "FusionSettings", "ReconRecord",
    "ReconResult", "ReconSettings", "SweepSettings", "TrackingResult", "TrackingSettings",
    "fuse_depth_maps", "get_depth_estimator", "get_tracker", "load_frames", "load_recon_record",
    "load_recon_settings", "plane_sweep", "reconstruct", "track_camera",
]

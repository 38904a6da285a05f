"""Monocular OC reconstruction: frames, tracking, plane-sweep depth, fusion (issue 4).

Entry point: :func:`reconstruct`. The stages are usable on their own:
:func:`load_frames`, :func:`track_camera`, :func:`plane_sweep`, :func:`fuse_depth_maps`.
"""

from colonmatch.recon.frames import Frames, FrameSettings, load_frames
from colonmatch.recon.fusion import FusionResult, FusionSettings, fuse_depth_maps
from colonmatch.recon.pipeline import ReconResult, ReconSettings, reconstruct
from colonmatch.recon.planesweep import DepthMap, SweepSettings, plane_sweep
from colonmatch.recon.tracking import TrackingResult, TrackingSettings, track_camera

__all__ = [
    "DepthMap", "FrameSettings", "Frames", "FusionResult", "FusionSettings", "ReconResult",
    "ReconSettings", "SweepSettings", "TrackingResult", "TrackingSettings", "fuse_depth_maps",
    "load_frames", "plane_sweep", "reconstruct", "track_camera",
]

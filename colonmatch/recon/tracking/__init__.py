"""Monocular camera tracking, one file per step (as :mod:`colonmatch.recon.planesweep`).

``klt`` (KLT tracks on locally normalised images, away from the invalid pixels),
``geometry`` (projection, triangulation, parallax), ``bundle`` (bundle adjustment),
``tracker`` (:func:`track_camera`: essential-matrix start, PnP, triangulation, windowed
and global BA), ``depth_range`` (the plane sweep's range from the track points) and
``settings`` (:class:`TrackingSettings`, :class:`TrackingResult`).
"""

from colonmatch.recon.tracking.bundle import bundle_adjust
from colonmatch.recon.tracking.depth_range import estimate_depth_range
from colonmatch.recon.tracking.geometry import check_parallax, project, triangulate
from colonmatch.recon.tracking.klt import klt_tracks, normalise_for_klt
from colonmatch.recon.tracking.settings import TrackingResult, TrackingSettings
from colonmatch.recon.tracking.tracker import track_camera

__all__ = [
    "TrackingResult",
    "TrackingSettings",
    "bundle_adjust",
    "check_parallax",
    "estimate_depth_range",
    "klt_tracks",
    "normalise_for_klt",
    "project",
    "track_camera",
    "triangulate",
]

"""The tracker's settings and result."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class TrackingSettings:
    """Attributes:
        max_features: KLT corners kept per frame.
        min_distance_px: between corners.
        fb_max_px: forward-backward KLT error above which a track ends.
        init_parallax_px: median rotation-compensated flow needed to start (essential matrix).
        min_angle_deg: ray angle needed to triangulate a new point.
        max_reproj_px: reprojection error above which a point or observation is dropped.
        ba_window: frames in the windowed bundle adjustment; ba_every: run it every n frames.
        global_ba: one full bundle adjustment at the end.
        normalise_px: KLT runs on images normalised by their local mean and deviation
            (Gaussian window of this sigma, pixels; 0 = on the gray levels). The light moves
            with the scope, so shading changes between frames; on the gray levels it pulls
            KLT along with the motion (see :func:`normalise_for_klt`).
    """

    max_features: int = 800
    min_distance_px: int = 7
    fb_max_px: float = 0.5
    init_parallax_px: float = 12.0
    min_angle_deg: float = 1.5
    max_reproj_px: float = 2.0
    ba_window: int = 10
    ba_every: int = 5
    global_ba: bool = True
    normalise_px: float = 5.0


@dataclasses.dataclass(frozen=True)
class TrackingResult:
    """Attributes:
        T_world_cam: (N, 4, 4) camera-to-world poses, world = first camera, unit = first baseline.
        points_world: (M, 3) triangulated track points.
        reprojection_rmse_px: after the final bundle adjustment.
        n_tracks: (N,) tracked points with a 3D point in each frame.
    """

    T_world_cam: np.ndarray
    points_world: np.ndarray
    reprojection_rmse_px: float
    n_tracks: np.ndarray

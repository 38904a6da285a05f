"""The plane sweep's depth range, from the track points the reference cameras see."""

from __future__ import annotations

import cv2
import numpy as np

from colonmatch.errors import InputError
from colonmatch.recon.frames import Frames
from colonmatch.recon.tracking.geometry import project, triangulate
from colonmatch.recon.tracking.klt import klt_tracks
from colonmatch.recon.tracking.settings import TrackingSettings


def estimate_depth_range(frames: Frames, T_world_cam: np.ndarray, refs: list[int], *,
                         points_world: np.ndarray | None = None, seed: int = 0,
                         lo_pct: float = 2.0, hi_pct: float = 98.0) -> tuple[float, float]:
    """(near, far) z-depth over the reference cameras, from track points.

    With given poses the points are triangulated from KLT tracks between each reference
    and the farthest frame of the sequence that still shares tracks with it.
    """
    K = frames.intrinsics.K
    T_cw = np.linalg.inv(T_world_cam)
    if points_world is None or len(points_world) < 10:
        cv2.setRNGSeed(seed)
        tracks = klt_tracks(frames, TrackingSettings())
        pts = []
        for r in refs:
            ids_r, uv_r = tracks[r]
            for f in (min(len(frames) - 1, r + 8), max(0, r - 8)):
                if f == r:
                    continue
                common, ir, jf = np.intersect1d(ids_r, tracks[f][0], return_indices=True)
                if len(common) < 8:
                    continue
                X, ang = triangulate(K, T_cw[r], T_cw[f], uv_r[ir], tracks[f][1][jf])
                ok = ang > 0.5
                pts.append(X[ok])
        points_world = np.concatenate(pts) if pts else np.zeros((0, 3))
    # Per reference, only the points it sees: a tracked map also holds points the camera has
    # passed, just in front of a later camera's plane but outside its image, which would
    # pull the near end of the range (on the paper phantom to a 30th of the far end).
    h, w = frames.gray.shape[1:]
    zs = []
    for r in refs:
        uv, z_r = project(K, T_cw[r], points_world)
        seen = (z_r > 0) & np.all((uv >= 0) & (uv <= [w - 1, h - 1]), axis=1)
        zs.append(z_r[seen])
    z = np.concatenate(zs)
    z = z[np.isfinite(z)]
    if len(z) < 10:
        raise InputError(frames.source, "cannot estimate the depth range: too few triangulated "
                         "points (no parallax?); pass --depth-range MIN MAX")
    near, far = np.percentile(z, [lo_pct, hi_pct])
    return float(near), float(max(far, near * 1.05))

"""KLT tracks: corners found away from the invalid pixels, followed forward and checked backward.

KLT runs on images normalised by their local mean and deviation (:func:`normalise_for_klt`),
not on the gray levels: the light moves with the scope.
"""

from __future__ import annotations

import cv2
import numpy as np

from colonmatch.recon.frames import Frames
from colonmatch.recon.tracking.settings import TrackingSettings


def _detect(gray: np.ndarray, avoid: np.ndarray, existing: np.ndarray, n: int,
            min_distance: int) -> np.ndarray:
    mask = np.where(avoid, 0, 255).astype(np.uint8)
    b = 8
    mask[:b], mask[-b:], mask[:, :b], mask[:, -b:] = 0, 0, 0, 0
    for x, y in existing.astype(int):
        cv2.circle(mask, (int(x), int(y)), min_distance, 0, -1)
    pts = cv2.goodFeaturesToTrack(gray, n, 0.005, min_distance, mask=mask, blockSize=7)
    return np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2)


def normalise_for_klt(gray: np.ndarray, sigma_px: float) -> np.ndarray:
    """(I − μ) / sqrt(σ² + 4) over a Gaussian window, as uint8 (±3.2 deviations).

    Shading from the scope's own light changes between frames with the distance and angle
    to the wall; KLT on gray levels takes part of that change for motion. On the suite's
    phantoms, against tracks predicted from the true depth and poses, the gray-level KLT
    of one frame step was off by a median 0.5-0.7 px with a bias along the motion; on these
    images 0.3-0.5 px without bias, as on renders of the bare texture without any light.
    """
    if sigma_px <= 0:
        return gray
    f = gray.astype(np.float32)
    mu = cv2.GaussianBlur(f, (0, 0), sigma_px)
    var = cv2.GaussianBlur((f - mu) ** 2, (0, 0), sigma_px)
    return np.clip((f - mu) / np.sqrt(var + 4.0) * 40.0 + 128.0, 0, 255).astype(np.uint8)


def klt_tracks(frames: Frames, settings: TrackingSettings) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per frame, (track ids (n,), pixel positions (n, 2)) of the KLT tracks alive in it."""
    lk = dict(winSize=(21, 21), maxLevel=3,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    h, w = frames.gray.shape[1:]
    images = [normalise_for_klt(g, settings.normalise_px) for g in frames.gray]
    pts = _detect(images[0], frames.invalid[0], np.zeros((0, 2)), settings.max_features,
                  settings.min_distance_px)
    ids = np.arange(len(pts))
    next_id = len(pts)
    out = [(ids, pts)]
    for i in range(1, len(frames)):
        prev, cur = images[i - 1], images[i]
        if len(pts):
            p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, pts.reshape(-1, 1, 2), None, **lk)
            p0b, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, **lk)
            p1, p0b = p1.reshape(-1, 2), p0b.reshape(-1, 2)
            ok = (st.ravel() == 1) & (st2.ravel() == 1)
            ok &= np.linalg.norm(p0b - pts, axis=1) < settings.fb_max_px
            ok &= (p1[:, 0] >= 1) & (p1[:, 0] < w - 1) & (p1[:, 1] >= 1) & (p1[:, 1] < h - 1)
            inside = np.clip(p1.astype(int), 0, [w - 1, h - 1])
            ok &= ~frames.invalid[i][inside[:, 1], inside[:, 0]]
            ids, pts = ids[ok], p1[ok]
        if len(pts) < 0.8 * settings.max_features:
            new = _detect(cur, frames.invalid[i], pts, settings.max_features - len(pts),
                          settings.min_distance_px)
            ids = np.concatenate([ids, np.arange(next_id, next_id + len(new))])
            pts = np.concatenate([pts, new]).astype(np.float32)
            next_id += len(new)
        out.append((ids, pts))
    return out

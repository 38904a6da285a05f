"""The monocular tracker: KLT tracks, essential-matrix start, PnP, triangulation, windowed BA.

Scale is free (the first baseline is one unit); the registration to CT recovers it.
Invalid pixels (highlights, the scope's border and overlay) are never tracked: the
highlights move with the light, not the wall.
"""

from __future__ import annotations

import cv2
import numpy as np

from colonmatch.errors import InputError
from colonmatch.recon.frames import Frames
from colonmatch.recon.tracking.bundle import bundle_adjust
from colonmatch.recon.tracking.geometry import (
    in_front,
    project,
    rotation_free_parallax,
    triangulate,
)
from colonmatch.recon.tracking.klt import klt_tracks
from colonmatch.recon.tracking.settings import TrackingResult, TrackingSettings


class _Map:
    """Tracks, their 3D points and the observations, grown frame by frame."""

    def __init__(self, tracks):
        self.tracks = tracks
        self.X: dict[int, np.ndarray] = {}


def _initialise(K, tracks, settings, source):
    ids0, uv0 = tracks[0]
    best = None
    for k in range(1, len(tracks)):
        idsk, uvk = tracks[k]
        common, i0, ik = np.intersect1d(ids0, idsk, return_indices=True)
        if len(common) < 30:
            break
        a, b = uv0[i0].astype(np.float64), uvk[ik].astype(np.float64)
        E, inl = cv2.findEssentialMat(a, b, K, cv2.RANSAC, 0.999, 1.0)
        if E is None or E.shape != (3, 3):
            continue
        _, R, t, inl2 = cv2.recoverPose(E, a, b, K, mask=inl)
        good = inl2.ravel() > 0
        if good.sum() < 30:
            continue
        par = rotation_free_parallax(K, R, a[good], b[good])
        if best is None or par > best[0]:
            best = (par, k, R, t.ravel(), common[good], a[good], b[good])
        if par >= settings.init_parallax_px:
            break
    if best is None or best[0] < settings.init_parallax_px:
        got = 0.0 if best is None else best[0]
        raise InputError(source, f"no parallax: the camera only rotates or barely moves "
                         f"(best translation-induced flow {got:.1f} px, need "
                         f"{settings.init_parallax_px:g} px)")
    return best[1:]


def track_camera(frames: Frames, *, settings: TrackingSettings = TrackingSettings(),
                 seed: int = 0) -> TrackingResult:
    """Track the camera through ``frames``; raise :class:`InputError` without parallax."""
    cv2.setRNGSeed(seed)
    K = frames.intrinsics.K
    tracks = klt_tracks(frames, settings)
    n = len(tracks)
    k, R, t, ids, a, b = _initialise(K, tracks, settings, frames.source)
    T_cw = np.tile(np.eye(4), (n, 1, 1))
    T_cw[k, :3, :3], T_cw[k, :3, 3] = R, t / np.linalg.norm(t)
    mp = _Map(tracks)
    X, ang = triangulate(K, T_cw[0], T_cw[k], a, b)
    for tid, x, g in zip(ids, X, ang, strict=True):
        if g > 0.2 * settings.min_angle_deg and in_front(T_cw[0], T_cw[k], x):
            mp.X[int(tid)] = x
    first_seen = {}
    for f, (fids, _) in enumerate(tracks):
        for tid in fids:
            first_seen.setdefault(int(tid), f)
    done = {0, k}
    for f in range(1, n):
        if f not in done:
            T_cw[f] = _pnp(K, mp, tracks[f], settings, frames.source, f)
            done.add(f)
        _triangulate_new(K, mp, tracks, f, T_cw, first_seen, settings)
        if f % settings.ba_every == 0 or f == n - 1:
            lo = max(0, f - settings.ba_window + 1)
            # Fixed frames just before the window anchor gauge and scale.
            T_cw = _ba(K, mp, T_cw, range(lo, f + 1), range(max(0, lo - settings.ba_window), f + 1),
                       fixed_before=max(lo, 2), settings=settings, max_nfev=10)
    if settings.global_ba:
        T_cw = _ba(K, mp, T_cw, range(1, n), range(0, n), fixed_before=1, settings=settings,
                   max_nfev=25)
    rmse, n_tr = _reprojection_stats(K, mp, tracks, T_cw)
    T_world_cam = np.linalg.inv(T_cw)
    pts = np.array(list(mp.X.values())) if mp.X else np.zeros((0, 3))
    return TrackingResult(T_world_cam=T_world_cam, points_world=pts,
                          reprojection_rmse_px=rmse, n_tracks=n_tr)


def _pnp(K, mp, track, settings, source, f):
    ids, uv = track
    sel = [i for i, tid in enumerate(ids) if int(tid) in mp.X]
    if len(sel) < 12:
        raise InputError(source, f"tracking lost at frame {f}: only {len(sel)} tracked points "
                         "with depth (too little texture or too fast motion)")
    Xw = np.array([mp.X[int(ids[i])] for i in sel])
    p = uv[sel].astype(np.float64)
    # A global minimal solver inside RANSAC: the iterative one started at the previous
    # pose can settle in a wrong local minimum on near-planar walls.
    ok, rvec, tvec, inl = cv2.solvePnPRansac(Xw, p, K, None, iterationsCount=200,
                                             reprojectionError=settings.max_reproj_px,
                                             confidence=0.999, flags=cv2.SOLVEPNP_SQPNP)
    if not ok or inl is None or len(inl) < 8:
        raise InputError(source, f"tracking lost at frame {f}: PnP found no consistent pose")
    inl = inl.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(Xw[inl], p[inl], K, None, rvec, tvec)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    return T


def _triangulate_new(K, mp, tracks, f, T_cw, first_seen, settings):
    ids, uv = tracks[f]
    cand = [i for i, tid in enumerate(ids) if int(tid) not in mp.X and first_seen[int(tid)] < f]
    if not cand:
        return
    by_start: dict[int, list[int]] = {}
    for i in cand:
        by_start.setdefault(first_seen[int(ids[i])], []).append(i)
    for f0, idx in by_start.items():
        ids0, uv0 = tracks[f0]
        pos0 = {int(t): j for j, t in enumerate(ids0)}
        a = np.array([uv0[pos0[int(ids[i])]] for i in idx])
        b = uv[idx]
        X, ang = triangulate(K, T_cw[f0], T_cw[f], a, b)
        ua, za = project(K, T_cw[f0], X)
        ub, zb = project(K, T_cw[f], X)
        err = np.maximum(np.linalg.norm(ua - a, axis=1), np.linalg.norm(ub - b, axis=1))
        good = ((ang >= settings.min_angle_deg) & (za > 0) & (zb > 0)
                & (err < settings.max_reproj_px))
        for i, x, g in zip(idx, X, good, strict=True):
            if g:
                mp.X[int(ids[i])] = x


def _bad_points(K, T_cw, X, of, op, ouv, n_points, max_err):
    """(n_points,) True for points behind a camera or reprojecting worse than max_err."""
    Xc = np.einsum("nij,nj->ni", T_cw[of, :3, :3], X[op]) + T_cw[of, :3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uvp = Xc[:, :2] / Xc[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    err = np.linalg.norm(uvp - ouv, axis=1)
    bad = np.zeros(n_points, bool)
    np.logical_or.at(bad, op, ~(err <= max_err) | (Xc[:, 2] <= 1e-6))
    return bad


def _ba(K, mp, T_cw, window, obs_frames, *, fixed_before, settings, max_nfev=20):
    window_ids = set()
    for f in window:
        window_ids.update(int(t) for t in mp.tracks[f][0] if int(t) in mp.X)
    free_frames = np.array([f for f in window if f >= fixed_before], int)
    if not window_ids or len(free_frames) == 0:
        return T_cw
    order = {tid: j for j, tid in enumerate(sorted(window_ids))}
    of, op, ouv = [], [], []
    for f in obs_frames:
        ids, uv = mp.tracks[f]
        for tid, p in zip(ids, uv, strict=True):
            j = order.get(int(tid))
            if j is not None:
                of.append(f)
                op.append(j)
                ouv.append(p)
    X = np.array([mp.X[tid] for tid in order])
    of, op, ouv = np.asarray(of), np.asarray(op), np.asarray(ouv, float)
    # Gross outliers (a point behind a camera, a KLT jump) would wreck the solver: drop first.
    gross = _bad_points(K, T_cw, X, of, op, ouv, len(X), 10 * settings.max_reproj_px)
    keep_obs = ~gross[op]
    T_new, X_new = bundle_adjust(K, T_cw, X, of[keep_obs], op[keep_obs], ouv[keep_obs],
                                 free_frames, np.flatnonzero(~gross),
                                 huber_px=settings.max_reproj_px, max_nfev=max_nfev)
    # Points that still reproject badly are dropped from the map.
    bad = gross | _bad_points(K, T_new, X_new, of, op, ouv, len(X), 3 * settings.max_reproj_px)
    for tid, j in order.items():
        if bad[j]:
            del mp.X[tid]
        else:
            mp.X[tid] = X_new[j]
    return T_new


def _reprojection_stats(K, mp, tracks, T_cw):
    errs, n_tr = [], np.zeros(len(tracks), int)
    for f, (ids, uv) in enumerate(tracks):
        sel = [i for i, t in enumerate(ids) if int(t) in mp.X]
        n_tr[f] = len(sel)
        if sel:
            X = np.array([mp.X[int(ids[i])] for i in sel])
            p, _ = project(K, T_cw[f], X)
            errs.append(np.linalg.norm(p - uv[sel], axis=1))
    e = np.concatenate(errs) if errs else np.zeros(1)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(np.minimum(e, 10.0) ** 2))), n_tr

"""Monocular camera tracking: KLT tracks, essential-matrix start, PnP, triangulation, windowed BA.

Scale is free (the first baseline is one unit); the registration to CT recovers it.
Highlights (the specular masks) are never tracked: they move with the light, not the wall.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from colonmatch.errors import InputError
from colonmatch.recon.frames import Frames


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


# ---------------------------------------------------------------- KLT tracks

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
    pts = _detect(images[0], frames.specular[0], np.zeros((0, 2)), settings.max_features,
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
            ok &= ~frames.specular[i][inside[:, 1], inside[:, 0]]
            ids, pts = ids[ok], p1[ok]
        if len(pts) < 0.8 * settings.max_features:
            new = _detect(cur, frames.specular[i], pts, settings.max_features - len(pts),
                          settings.min_distance_px)
            ids = np.concatenate([ids, np.arange(next_id, next_id + len(new))])
            pts = np.concatenate([pts, new]).astype(np.float32)
            next_id += len(new)
        out.append((ids, pts))
    return out


# ---------------------------------------------------------------- geometry helpers

def _project(K: np.ndarray, T_cam_world: np.ndarray, X: np.ndarray) -> tuple[np.ndarray,
                                                                            np.ndarray]:
    Xc = X @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = Xc[:, :2] / Xc[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return uv, Xc[:, 2]


def triangulate(K: np.ndarray, T_cw_a: np.ndarray, T_cw_b: np.ndarray, uv_a: np.ndarray,
                uv_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 3) from two views (T_cam_world each) and their ray angles in degrees (n,)."""
    Pa, Pb = K @ T_cw_a[:3], K @ T_cw_b[:3]
    Xh = cv2.triangulatePoints(Pa, Pb, uv_a.T.astype(np.float64), uv_b.T.astype(np.float64))
    X = (Xh[:3] / Xh[3]).T
    ca = -T_cw_a[:3, :3].T @ T_cw_a[:3, 3]
    cb = -T_cw_b[:3, :3].T @ T_cw_b[:3, 3]
    ra, rb = X - ca, X - cb
    cos = np.einsum("ij,ij->i", ra, rb) / (np.linalg.norm(ra, axis=1)
                                           * np.linalg.norm(rb, axis=1) + 1e-12)
    return X, np.degrees(np.arccos(np.clip(cos, -1, 1)))


def _rotation_free_parallax(K: np.ndarray, R_ba: np.ndarray, uv_a: np.ndarray,
                            uv_b: np.ndarray) -> float:
    """Median flow left after removing the rotation R_ba (pixels): the parallax."""
    Hr = K @ R_ba @ np.linalg.inv(K)
    p = np.column_stack([uv_a, np.ones(len(uv_a))]) @ Hr.T
    return float(np.median(np.linalg.norm(p[:, :2] / p[:, 2:] - uv_b, axis=1)))


def check_parallax(T_world_cam: np.ndarray, *, source: str) -> None:
    """Given poses must translate: a camera that only rotates gives no depth."""
    c = T_world_cam[:, :3, 3]
    spread = np.linalg.norm(c - c[0], axis=1).max()
    if spread <= 1e-9 * (1.0 + np.abs(c).max()):
        raise InputError(source, "the cameras do not translate (pure rotation or no motion): "
                         "no parallax for a reconstruction")


# ---------------------------------------------------------------- bundle adjustment

def bundle_adjust(K: np.ndarray, T_cw: np.ndarray, X: np.ndarray, obs_frame: np.ndarray,
                  obs_point: np.ndarray, obs_uv: np.ndarray, free_frames: np.ndarray,
                  free_points: np.ndarray, *, huber_px: float = 2.0,
                  max_nfev: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Minimise reprojection errors over the free poses (T_cam_world) and points.

    Observations of fixed frames still constrain the free points, which pins gauge and scale.
    """
    F, P = len(free_frames), len(free_points)
    fmap = -np.ones(len(T_cw), int)
    fmap[free_frames] = np.arange(F)
    pmap = -np.ones(len(X), int)
    pmap[free_points] = np.arange(P)
    sel = pmap[obs_point] >= 0
    of, op, ouv = obs_frame[sel], obs_point[sel], obs_uv[sel]
    if len(of) == 0 or P == 0:
        return T_cw, X
    # Poses are updated on the left, R = exp([ω]×) R0, so that the Jacobian at the current
    # estimate is the classic −[R X]× block; x = (ω, t) per free frame, then the points.
    R0 = T_cw[free_frames, :3, :3].copy()
    x0 = np.concatenate([np.column_stack([np.zeros((F, 3)), T_cw[free_frames, :3, 3]]).ravel(),
                         X[free_points].ravel()])
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    R_all, t_all = T_cw[:, :3, :3].copy(), T_cw[:, :3, 3].copy()
    fi, pi = fmap[of], pmap[op]
    n_obs = len(of)
    has_pose = fi >= 0

    def unpack(x):
        pose = x[:6 * F].reshape(F, 6)
        R, t = R_all.copy(), t_all.copy()
        R[free_frames] = Rotation.from_rotvec(pose[:, :3]).as_matrix() @ R0
        t[free_frames] = pose[:, 3:]
        return R, t, x[6 * F:].reshape(P, 3)

    def camera_points(x):
        R, t, pts = unpack(x)
        RX = np.einsum("nij,nj->ni", R[of], pts[pi])
        return RX, RX + t[of], R[of]

    def residuals(x):
        _, Xc, _ = camera_points(x)
        z = np.maximum(Xc[:, 2], 1e-6)
        return np.column_stack([fx * Xc[:, 0] / z + cx - ouv[:, 0],
                                fy * Xc[:, 1] / z + cy - ouv[:, 1]]).ravel()

    rows = np.repeat(np.arange(2 * n_obs), 9).reshape(n_obs, 2, 9)
    pose_cols = 6 * np.maximum(fi, 0)[:, None] + np.arange(6)
    point_cols = 6 * F + 3 * pi[:, None] + np.arange(3)
    cols = np.broadcast_to(np.concatenate([pose_cols, point_cols], 1)[:, None], (n_obs, 2, 9))

    def jacobian(x):
        RX, Xc, R = camera_points(x)
        z = np.maximum(Xc[:, 2], 1e-6)
        # d(u, v)/dXc, (n, 2, 3).
        Jp = np.zeros((n_obs, 2, 3))
        Jp[:, 0, 0] = fx / z
        Jp[:, 0, 2] = -fx * Xc[:, 0] / z**2
        Jp[:, 1, 1] = fy / z
        Jp[:, 1, 2] = -fy * Xc[:, 1] / z**2
        skew = np.zeros((n_obs, 3, 3))  # dXc/dω = −[R X]×
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = RX[:, 2], -RX[:, 1], RX[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = -RX[:, 2], RX[:, 1], -RX[:, 0]
        data = np.concatenate([Jp @ skew, Jp, Jp @ R], axis=2)
        data[~has_pose, :, :6] = 0.0
        return csr_matrix((data.ravel(), (rows.ravel(), cols.ravel())),
                          shape=(2 * n_obs, len(x0)))

    # soft-L1 rather than Huber: scipy's trf stalls with Huber when many residuals start
    # beyond the threshold (Huber has no curvature there).
    res = least_squares(residuals, x0, jac=jacobian, loss="soft_l1", f_scale=huber_px,
                        x_scale="jac", method="trf", tr_solver="lsmr", max_nfev=max_nfev,
                        xtol=1e-8)
    R_new, t_new, _ = unpack(res.x)
    T_out = T_cw.copy()
    T_out[free_frames, :3, :3] = R_new[free_frames]
    T_out[free_frames, :3, 3] = t_new[free_frames]
    X_out = X.copy()
    X_out[free_points] = res.x[6 * F:].reshape(P, 3)
    return T_out, X_out


# ---------------------------------------------------------------- the tracker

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
        par = _rotation_free_parallax(K, R, a[good], b[good])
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
        if g > 0.2 * settings.min_angle_deg and _in_front(T_cw[0], T_cw[k], x):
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


def _in_front(T_a, T_b, x) -> bool:
    return (T_a[:3, :3] @ x + T_a[:3, 3])[2] > 0 and (T_b[:3, :3] @ x + T_b[:3, 3])[2] > 0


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
        ua, za = _project(K, T_cw[f0], X)
        ub, zb = _project(K, T_cw[f], X)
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
            p, _ = _project(K, T_cw[f], X)
            errs.append(np.linalg.norm(p - uv[sel], axis=1))
    e = np.concatenate(errs) if errs else np.zeros(1)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(np.minimum(e, 10.0) ** 2))), n_tr


# ---------------------------------------------------------------- depth range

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
        uv, z_r = _project(K, T_cw[r], points_world)
        seen = (z_r > 0) & np.all((uv >= 0) & (uv <= [w - 1, h - 1]), axis=1)
        zs.append(z_r[seen])
    z = np.concatenate(zs)
    z = z[np.isfinite(z)]
    if len(z) < 10:
        raise InputError(frames.source, "cannot estimate the depth range: too few triangulated "
                         "points (no parallax?); pass --depth-range MIN MAX")
    near, far = np.percentile(z, [lo_pct, hi_pct])
    return float(near), float(max(far, near * 1.05))

"""Bundle adjustment: reprojection errors minimised over free poses and points (soft L1)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation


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

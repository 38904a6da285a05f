"""Rigid and similarity transform helpers on 4x4 matrices and (N, 3) arrays.

A similarity is ``T = [s·R | t]`` (uniform scale ``s > 0``, rotation ``R``): the OC → CT map
of a registration, the Umeyama fit of a trajectory. :func:`similarity_parts` is the one place
that splits it; :func:`registered_camera` the one place that moves a camera through it.
"""

from __future__ import annotations

import numpy as np


def apply_T(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points; a stack T (B, 4, 4) gives (B, N, 3)."""
    if T.ndim == 2:
        return points @ T[:3, :3].T + T[:3, 3]
    return points @ np.swapaxes(T[:, :3, :3], 1, 2) + T[:, None, :3, 3]


def similarity_scale(T: np.ndarray) -> np.ndarray:
    """The uniform scale of a similarity: the cube root of its linear part's determinant.

    Args:
        T: (4, 4), or a stack (..., 4, 4); the dtype is kept (no conversion).

    Returns:
        A scalar for (4, 4), else (...,).
    """
    return np.cbrt(np.linalg.det(T[..., :3, :3]))


def similarity_parts(T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split ``T = [s·R | t]`` into ``(s, R, t)``, with ``R = T[:3, :3] / s``.

    Args:
        T: (4, 4) similarity, or a stack (B, 4, 4) of them.

    Returns:
        s: scalar, or (B,). R: (3, 3), or (B, 3, 3). t: (3,), or (B, 3), a copy.
    """
    s = similarity_scale(T)
    R = T[..., :3, :3] / s[..., None, None]
    return s, R, T[..., :3, 3].copy()


def registered_camera(T_ct_oc: np.ndarray, T_oc_cam: np.ndarray) -> np.ndarray:
    """The OC camera placed in CT by a registration: (4, 4) rigid ``T_ct_cam``.

    ``T_ct_oc = [s·R | t]`` maps OC points to CT mm. The camera centre is a point, so it moves
    as points do (``s·R·c + t``); its axes are directions, so they turn by ``R`` alone. The
    scale is left out of the camera: the virtual camera looks at CT millimetres, and a
    similarity scales distances but not angles, so the frame's rays (its intrinsics) and the
    camera's orientation are the same in both worlds, only the depths are ``s`` times longer.

    Args:
        T_ct_oc: (4, 4) similarity, OC → CT.
        T_oc_cam: (4, 4) camera → OC world (TUM ``T_world_cam``); its rotation may carry a
            scale too (it is removed the same way).
    """
    T_ct_oc = np.asarray(T_ct_oc, float)
    T_oc_cam = np.asarray(T_oc_cam, float)
    _, R, t = similarity_parts(T_ct_oc)
    _, R_cam, _ = similarity_parts(T_oc_cam)
    T = np.eye(4)
    T[:3, :3] = R @ R_cam
    T[:3, 3] = T_ct_oc[:3, :3] @ T_oc_cam[:3, 3] + t
    return T


# The quaternion maths stays hand-written: scipy's Rotation.from_quat().as_matrix() and
# from_matrix().as_quat(canonical=True) give the same rotations but not the same bits (they
# differed on 92 % and 72 % of 10^5 random rotations), and these feed the TUM poses files and
# the phantom's geometry, whose bytes are fixed.
def quat_to_R(q_xyzw: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), normalised here, to a (3, 3) rotation matrix."""
    x, y, z, w = np.asarray(q_xyzw, dtype=float) / np.linalg.norm(q_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to unit quaternion (x, y, z, w), w >= 0."""
    m = np.asarray(R, dtype=float)
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def T_from_tq(t: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    """(4, 4) rigid transform from a translation (3,) and a quaternion (x, y, z, w)."""
    T = np.eye(4)
    T[:3, :3] = quat_to_R(q_xyzw)
    T[:3, 3] = t
    return T


def tq_from_T(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translation (3,), quaternion (x, y, z, w) with w >= 0) of a (4, 4) rigid transform."""
    return T[:3, 3].copy(), R_to_quat(T[:3, :3])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """T_world_cam for an OpenCV camera (x right, y down, z forward) at ``eye`` looking at ``target``."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle of a (3, 3) rotation, degrees in [0, 180]."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def umeyama(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = True) -> np.ndarray:
    """Similarity (or rigid) T minimising |dst - T(src)|^2 (Umeyama 1991).

    src, dst: (N, 3) each, giving T (4, 4); or stacks (B, N, 3), giving (B, 4, 4), one
    independent fit per row (the same arithmetic as one at a time).
    """
    if src.ndim == 2:
        return umeyama(src[None], dst[None], with_scale=with_scale)[0]
    mu_s, mu_d = src.mean(1), dst.mean(1)                       # (B, 3)
    a, b = src - mu_s[:, None], dst - mu_d[:, None]
    cov = np.swapaxes(b, 1, 2) @ a / src.shape[1]               # (B, 3, 3)
    U, S, Vt = np.linalg.svd(cov)
    D = np.ones_like(S)
    D[np.linalg.det(U) * np.linalg.det(Vt) < 0, 2] = -1
    R = U @ (D[:, :, None] * Vt)
    s = (S * D).sum(1) / (a**2).sum(2).mean(1) if with_scale else np.ones(len(src))
    T = np.tile(np.eye(4), (len(src), 1, 1))
    T[:, :3, :3] = s[:, None, None] * R
    T[:, :3, 3] = mu_d - s[:, None] * (R @ mu_s[:, :, None])[:, :, 0]
    return T

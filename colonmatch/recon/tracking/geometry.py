"""Two-view geometry of the tracker: projection, triangulation, parallax."""

from __future__ import annotations

import cv2
import numpy as np

from colonmatch.errors import InputError


def project(K: np.ndarray, T_cam_world: np.ndarray, X: np.ndarray) -> tuple[np.ndarray,
                                                                           np.ndarray]:
    """Pixels (n, 2) and camera z-depths (n,) of world points ``X`` (n, 3)."""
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


def rotation_free_parallax(K: np.ndarray, R_ba: np.ndarray, uv_a: np.ndarray,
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


def in_front(T_a, T_b, x) -> bool:
    """Point ``x`` lies in front of both cameras (T_cam_world each)."""
    return (T_a[:3, :3] @ x + T_a[:3, 3])[2] > 0 and (T_b[:3, :3] @ x + T_b[:3, 3])[2] > 0

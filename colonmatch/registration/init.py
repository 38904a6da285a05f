"""Shared multi-start initialisation: the OC cloud arrives in an arbitrary frame and scale.

Every method starts from the same K similarities per patch: centroids aligned, the
cloud's viewing direction turned onto the patch normal (both signs), ``n_rotations``
turns about that normal, and a scale guess from the clouds' extents.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class InitSettings:
    """Multi-start settings (2 signs x 8 turns = 16 starts: CPD's basin is about 45 deg)."""

    n_rotations: int = 8
    both_signs: bool = True
    scale: bool = True           # False: metric reconstruction, keep scale 1


def viewing_direction(points: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """(3,) unit direction the surface faces: mean normal, else the axis of least spread.

    Args:
        points: (N, 3).  normals: optional (N, 3), e.g. pointing into the lumen.
    """
    if normals is not None and len(normals) == len(points):
        m = np.nanmean(np.asarray(normals, float), 0)
        if np.isfinite(m).all() and np.linalg.norm(m) > 1e-6:
            return m / np.linalg.norm(m)
    c = points - points.mean(0)
    _, _, Vt = np.linalg.svd(c, full_matrices=False)
    return Vt[2]


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking unit vector ``a`` onto unit vector ``b`` (Rodrigues)."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if np.linalg.norm(v) < 1e-9:
        if c > 0:
            return np.eye(3)
        p = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        p /= np.linalg.norm(p)
        return 2 * np.outer(p, p) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1 + c)


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` (rad) about unit ``axis``."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def lateral_extent(points: np.ndarray, direction: np.ndarray) -> float:
    """RMS distance from the centroid across ``direction`` (the extent seen by the camera)."""
    c = points - points.mean(0)
    c = c - np.outer(c @ direction, direction)
    return float(np.sqrt((c**2).sum(1).mean()))


def initial_transforms(source: np.ndarray, target: np.ndarray, *,
                       source_dir: np.ndarray, target_normal: np.ndarray,
                       settings: InitSettings = InitSettings()) -> np.ndarray:
    """The K starting similarities target <- source.

    Args:
        source: (M, 3) OC cloud.  target: (N, 3) patch points.
        source_dir: (3,) viewing direction of the source (see :func:`viewing_direction`).
        target_normal: (3,) patch normal.
    Returns:
        (K, 4, 4) with K = n_rotations * (2 if both_signs else 1).
    """
    n = target_normal / np.linalg.norm(target_normal)
    d = source_dir / np.linalg.norm(source_dir)
    s = 1.0
    if settings.scale:
        s = lateral_extent(target, n) / max(lateral_extent(source, d), 1e-12)
    mu_s, mu_t = source.mean(0), target.mean(0)
    Ts = []
    for sign in (1.0, -1.0) if settings.both_signs else (1.0,):
        R0 = rotation_between(sign * d, n)
        for k in range(settings.n_rotations):
            R = axis_rotation(n, 2 * np.pi * k / settings.n_rotations) @ R0
            T = np.eye(4)
            T[:3, :3] = s * R
            T[:3, 3] = mu_t - s * R @ mu_s
            Ts.append(T)
    return np.array(Ts)

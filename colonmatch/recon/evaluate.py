"""Accuracy of a reconstruction against ground truth: pose alignment, ATE, wall distance, coverage."""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.transforms import umeyama


def align_trajectory(T_est: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """Similarity S (4×4) taking the estimated world to the true one (Umeyama 1991).

    Camera centres alone leave the roll about a straight path free, so each camera also
    contributes points one path-length-scaled unit along its x, y and z axes.
    """
    c_est, c_gt = T_est[:, :3, 3], T_gt[:, :3, 3]
    s = umeyama(c_est, c_gt)
    scale = np.cbrt(np.linalg.det(s[:3, :3]))
    L = max(float(np.linalg.norm(np.ptp(c_gt, axis=0))), 1e-9)
    src = [c_est] + [c_est + T_est[:, :3, k] * (L / scale) for k in range(3)]
    dst = [c_gt] + [c_gt + T_gt[:, :3, k] * L for k in range(3)]
    return umeyama(np.concatenate(src), np.concatenate(dst))


def apply_similarity(S: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """Poses moved by a similarity; rotations stay orthonormal."""
    scale = np.cbrt(np.linalg.det(S[:3, :3]))
    out = T_world_cam.copy()
    out[:, :3, :3] = (S[:3, :3] / scale) @ T_world_cam[:, :3, :3]
    out[:, :3, 3] = T_world_cam[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
    return out


def absolute_trajectory_error(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """(RMSE of camera centres after similarity alignment, path length of the truth)."""
    aligned = apply_similarity(align_trajectory(T_est, T_gt), T_est)
    err = np.linalg.norm(aligned[:, :3, 3] - T_gt[:, :3, 3], axis=1)
    path = float(np.linalg.norm(np.diff(T_gt[:, :3, 3], axis=0), axis=1).sum())
    return float(np.sqrt(np.mean(err**2))), path


@dataclasses.dataclass(frozen=True)
class WallAccuracy:
    """Distances of reconstructed points to the true wall and coverage of the seen wall."""

    median_mm: float
    p90_mm: float
    coverage: float
    n_points: int


def wall_accuracy(points: np.ndarray, scene, seen_wall: np.ndarray, *,
                  cover_tol_mm: float = 1.0) -> WallAccuracy:
    """Score points (N, 3) against the true wall.

    Args:
        scene: an ``open3d.t.geometry.RaycastingScene`` holding the true wall.
        seen_wall: (M, 3) true wall points that the cameras saw (the region to cover).
        cover_tol_mm: a seen-wall point is covered when a reconstructed point is this close.
    """
    import open3d as o3d
    from scipy.spatial import cKDTree

    d = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
    near, _ = cKDTree(points).query(seen_wall, distance_upper_bound=cover_tol_mm)
    return WallAccuracy(median_mm=float(np.median(d)), p90_mm=float(np.percentile(d, 90)),
                        coverage=float(np.isfinite(near).mean()), n_points=len(points))

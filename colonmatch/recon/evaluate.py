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


def seen_wall_points(case_dir, frames: list[int], *, around_mm: float | None = None,
                     centre=None, voxel_mm: float = 0.5) -> np.ndarray:
    """True wall points that ``frames`` saw: their depth_gt back-projected (case folder)."""
    from pathlib import Path

    import open3d as o3d

    from colonmatch.io.intrinsics import read_intrinsics
    from colonmatch.io.trajectory import read_tum

    case_dir = Path(case_dir)
    k = read_intrinsics(case_dir / "intrinsics.json")
    _, T = read_tum(case_dir / "trajectory_gt.txt")
    pts = []
    for f in frames:
        d = np.load(case_dir / "depth_gt" / f"{f:06d}.npy")
        kf = k.upper_field() if d.shape[0] != k.height else k
        h, w = d.shape
        v, u = np.mgrid[0:h, 0:w]
        ok = np.isfinite(d)
        z = d[ok]
        X = np.column_stack([(u[ok] - kf.cx) / kf.fx * z, (v[ok] - kf.cy) / kf.fy * z, z])
        pts.append(X @ T[f][:3, :3].T + T[f][:3, 3])
    P = np.concatenate(pts)
    if around_mm is not None:
        P = P[np.linalg.norm(P - np.asarray(centre), axis=1) <= around_mm]
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P)).voxel_down_sample(voxel_mm)
    return np.asarray(pc.points)


def evaluate_case(case_dir, rec_dir, *, around_mm: float = 15.0) -> dict:
    """Score a reconstruction folder against a phantom case folder (docs/formats.md).

    Tracked (scale-free) poses are first aligned to the truth by a similarity on the
    trajectory (Umeyama); the cloud moves with them.
    """
    from pathlib import Path

    import open3d as o3d

    from colonmatch.ctc.annotations import read_annotations
    from colonmatch.io.ply import read_ply
    from colonmatch.io.trajectory import read_tum
    from colonmatch.recon.record import load_recon_record

    case_dir, rec_dir = Path(case_dir), Path(rec_dir)
    truth = read_annotations(case_dir / "truth.json")
    info = load_recon_record(rec_dir)
    polyp = next(p for p in truth.polyps if p.polyp_id == truth.target_polyp_id)
    _, T_gt = read_tum(case_dir / "trajectory_gt.txt")
    _, T_est = read_tum(rec_dir / "poses.txt")
    P = read_ply(rec_dir / "cloud.ply").points
    out = {"poses": info.poses, "cost": info.settings["sweep"]["cost"]}
    if info.tracked:
        S = align_trajectory(T_est, T_gt)
        P = P @ S[:3, :3].T + S[:3, 3]
        ate, path = absolute_trajectory_error(T_est, T_gt)
        out.update(ate_mm=ate, path_mm=path, ate_over_path=ate / path)
    mesh = o3d.io.read_triangle_mesh(str(case_dir / "phantom.stl"))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    seen = seen_wall_points(case_dir, list(info.reference_frames), around_mm=around_mm,
                            centre=polyp.center_mm)
    acc = wall_accuracy(P, scene, seen)
    near = np.linalg.norm(P - polyp.center_mm, axis=1) <= around_mm
    acc_near = wall_accuracy(P[near], scene, seen) if near.sum() > 10 else None
    out.update(dataclasses.asdict(acc))
    if acc_near is not None:
        out.update(near_polyp_median_mm=acc_near.median_mm, near_polyp_p90_mm=acc_near.p90_mm)
    out["timings_s"] = info.timings_s
    return out


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(evaluate_case(sys.argv[1], sys.argv[2]), indent=2))

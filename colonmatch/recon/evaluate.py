"""Accuracy of a reconstruction against ground truth: pose alignment, ATE, wall distance, coverage.

The ATE is the figure papers report through evo (Grupp 2017, https://github.com/MichaelGrupp/evo):
``evo_ape tum gt.txt est.txt --align --correct_scale``, i.e. the poses associated by nearest
timestamp (within ``--t_max_diff``, 0.01 s), the estimated camera positions mapped onto the true
ones by the least-squares similarity (Umeyama 1991, with scale), then the RMSE of the position
differences (the translation part of the absolute pose error). :func:`ape_tum` and
:func:`ape_translation` reproduce it (checked against evo 1.38.1 in tests/test_ate_evo.py).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from colonmatch.ctc.mesh import ColonMesh
from colonmatch.errors import InputError
from colonmatch.transforms import similarity_parts, similarity_scale, umeyama


@dataclasses.dataclass(frozen=True, eq=False)
class APEResult:
    """Absolute pose error, translation part, in the reference's units (evo's statistics).

    Attributes:
        rmse, mean, median, std, min, max, sse: of the per-pose position errors (std is the
            population deviation, as numpy and evo compute it).
        n_pairs: poses compared.
        S_ref_est: (4, 4) the similarity applied to the estimate (identity: not aligned).
        scale: its scale (1 without scale correction).
        ref_indices, est_indices: (n_pairs,) the associated rows of each trajectory.
        errors: (n_pairs,) the per-pose position errors.
    """

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    n_pairs: int
    S_ref_est: np.ndarray
    scale: float
    ref_indices: np.ndarray
    est_indices: np.ndarray
    errors: np.ndarray


def associate_by_time(stamps_ref: np.ndarray, stamps_est: np.ndarray, *,
                      t_max_diff: float = 0.01,
                      t_offset_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of poses by nearest timestamp, exactly as evo's ``nearest_time`` sync.

    evo walks the trajectory with fewer poses (the estimate on a tie) and takes, for each of
    its stamps, the nearest stamp of the other within ``t_max_diff`` (the earlier one on an
    exact tie); ``t_offset_s`` is added to the estimate's stamps. A pose of the longer one can
    be taken twice. Sorted stamps are assumed (read_tum guarantees them).

    Returns:
        (ref_indices, est_indices), each (K,).

    Raises:
        InputError: no pair within ``t_max_diff``.
    """
    ref = np.asarray(stamps_ref, dtype=np.float64)
    est = np.asarray(stamps_est, dtype=np.float64) + t_offset_s
    est_longer = len(est) > len(ref)
    short, long_ = (ref, est) if est_longer else (est, ref)
    i_short, i_long = [], []
    for i, s in enumerate(short):
        if s < long_[0] - t_max_diff or s > long_[-1] + t_max_diff:
            continue
        j = min(int(np.searchsorted(long_, s, side="right")), len(long_) - 1)
        ub = long_[j] - s
        lb = s - long_[j - 1] if j > 0 else np.inf
        if ub <= t_max_diff and ub < lb:
            best = j
        elif lb <= t_max_diff and lb <= ub:
            best = j - 1
        else:
            continue
        i_short.append(i)
        i_long.append(best)
    if not i_short:
        raise InputError("trajectories", f"no matching timestamps within {t_max_diff} s "
                         f"(time offset {t_offset_s} s)")
    a, b = np.array(i_short, dtype=np.int64), np.array(i_long, dtype=np.int64)
    return (a, b) if est_longer else (b, a)


def ape_translation(T_ref: np.ndarray, T_est: np.ndarray, *, align: bool = True,
                    correct_scale: bool = True) -> APEResult:
    """evo's APE (translation part) of index-matched poses, (N, 4, 4) each (or (N, 3) positions).

    ``align`` / ``correct_scale`` are evo's ``--align`` / ``--correct_scale``: the estimate's
    positions are mapped by the Umeyama (1991) fit, rigid or similarity, on all poses; scale
    alone (``correct_scale`` without ``align``) is evo's ``only_scale``.

    Raises:
        InputError: shapes differ, or every position is the same (nothing to fit). Positions
            on one line, which evo refuses ("Degenerate covariance rank"), are scored.
    """
    p_ref = _positions(T_ref)
    p_est = _positions(T_est)
    if p_ref.shape != p_est.shape:
        raise InputError("trajectories", f"{len(p_est)} estimated poses for {len(p_ref)} true ones")
    S = np.eye(4)
    if align or correct_scale:
        a, b = p_est - p_est.mean(0), p_ref - p_ref.mean(0)
        d = np.linalg.svd(b.T @ a / len(a), compute_uv=False)
        # evo also refuses positions on one line (rank 1); their fit leaves only a rotation
        # about that line free, which moves no position, so the figure is still unique.
        if np.count_nonzero(d > np.finfo(d.dtype).eps) < 1:
            raise InputError("trajectories", f"degenerate for the alignment ({len(p_ref)} "
                             "poses, all at one position): Umeyama alignment is not possible")
        S = umeyama(p_est, p_ref, with_scale=correct_scale)
        if not align:       # evo's only_scale: the scale of the fit, no rotation or shift
            S = np.diag([*(similarity_scale(S),) * 3, 1.0])
    scale = float(similarity_scale(S))
    e = np.linalg.norm(p_est @ S[:3, :3].T + S[:3, 3] - p_ref, axis=1)
    n = len(e)
    return APEResult(rmse=float(np.sqrt(np.mean(e**2))), mean=float(np.mean(e)),
                     median=float(np.median(e)), std=float(np.std(e)), min=float(e.min()),
                     max=float(e.max()), sse=float(np.sum(e**2)), n_pairs=n, S_ref_est=S,
                     scale=scale, ref_indices=np.arange(n), est_indices=np.arange(n), errors=e)


def ape_tum(ref_path: str | Path, est_path: str | Path, *, t_max_diff: float = 0.01,
            t_offset_s: float = 0.0, align: bool = True, correct_scale: bool = True) -> APEResult:
    """``evo_ape tum REF EST --align --correct_scale`` on two TUM files, without evo.

    Args:
        ref_path: the ground truth; its units are the result's.
        est_path: the estimate.
        t_max_diff, t_offset_s: evo's ``--t_max_diff`` (0.01 s) and ``--t_offset``.
    """
    from colonmatch.io.trajectory import read_tum

    t_ref, T_ref = read_tum(ref_path)
    t_est, T_est = read_tum(est_path)
    try:
        i_ref, i_est = associate_by_time(t_ref, t_est, t_max_diff=t_max_diff,
                                         t_offset_s=t_offset_s)
    except InputError as exc:
        raise InputError(est_path, f"{exc.problem} with {ref_path}") from None
    r = ape_translation(T_ref[i_ref], T_est[i_est], align=align, correct_scale=correct_scale)
    return dataclasses.replace(r, ref_indices=i_ref, est_indices=i_est)


def _positions(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    return T[:, :3, 3] if T.ndim == 3 else T


def align_trajectory(T_est: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """Similarity S (4×4) taking the estimated world to the true one (Umeyama 1991).

    Camera centres alone leave the roll about a straight path free, so each camera also
    contributes points one path-length-scaled unit along its x, y and z axes.
    """
    c_est, c_gt = T_est[:, :3, 3], T_gt[:, :3, 3]
    s = umeyama(c_est, c_gt)
    scale = similarity_scale(s)
    L = max(float(np.linalg.norm(np.ptp(c_gt, axis=0))), 1e-9)
    src = [c_est] + [c_est + T_est[:, :3, k] * (L / scale) for k in range(3)]
    dst = [c_gt] + [c_gt + T_gt[:, :3, k] * L for k in range(3)]
    return umeyama(np.concatenate(src), np.concatenate(dst))


def apply_similarity(S: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """Poses moved by a similarity; rotations stay orthonormal."""
    _, R, _ = similarity_parts(S)
    out = T_world_cam.copy()
    out[:, :3, :3] = R @ T_world_cam[:, :3, :3]
    out[:, :3, 3] = T_world_cam[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
    return out


def absolute_trajectory_error(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """(ATE, path length of the truth) of index-matched poses (N, 4, 4), in the truth's units.

    The ATE is evo's (``evo_ape --align --correct_scale``, :func:`ape_translation`): RMSE of
    the camera centres after the least-squares similarity on the centres alone, the figure
    papers report (a fit that also used points along each camera's axes would give another).
    """
    path = float(np.linalg.norm(np.diff(T_gt[:, :3, 3], axis=0), axis=1).sum())
    return ape_translation(T_gt, T_est).rmse, path


@dataclasses.dataclass(frozen=True)
class WallAccuracy:
    """Distances of reconstructed points to the true wall and coverage of the seen wall."""

    median_mm: float
    p90_mm: float
    coverage: float
    n_points: int


def wall_accuracy(points: np.ndarray, wall: ColonMesh, seen_wall: np.ndarray, *,
                  cover_tol_mm: float = 1.0) -> WallAccuracy:
    """Score points (N, 3) against the true wall.

    Args:
        wall: the true wall (the phantom's printed mesh).
        seen_wall: (M, 3) true wall points that the cameras saw (the region to cover).
        cover_tol_mm: a seen-wall point is covered when a reconstructed point is this close.
    """
    from scipy.spatial import cKDTree

    # The statistics are taken over Open3D's float32 distances (the widening is exact).
    d = wall.distance(points).astype(np.float32)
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
    trajectory (:func:`align_trajectory`: camera centres and axes, so that the roll about a
    straight path is fixed); the cloud moves with them. ``ate_mm`` is evo's figure
    (:func:`absolute_trajectory_error`).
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
    out = {"poses": info.poses, "cost": info.settings.sweep.cost}
    if info.tracked:
        S = align_trajectory(T_est, T_gt)
        P = P @ S[:3, :3].T + S[:3, 3]
        ate, path = absolute_trajectory_error(T_est, T_gt)
        out.update(ate_mm=ate, path_mm=path, ate_over_path=ate / path)
    mesh = o3d.io.read_triangle_mesh(str(case_dir / "phantom.stl"))
    wall = ColonMesh.from_open3d(mesh)
    seen = seen_wall_points(case_dir, list(info.reference_frames), around_mm=around_mm,
                            centre=polyp.center_mm)
    acc = wall_accuracy(P, wall, seen)
    near = np.linalg.norm(P - polyp.center_mm, axis=1) <= around_mm
    acc_near = wall_accuracy(P[near], wall, seen) if near.sum() > 10 else None
    out.update(dataclasses.asdict(acc))
    if acc_near is not None:
        out.update(near_polyp_median_mm=acc_near.median_mm, near_polyp_p90_mm=acc_near.p90_mm)
    out["timings_s"] = info.timings_s
    return out


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(evaluate_case(sys.argv[1], sys.argv[2]), indent=2))

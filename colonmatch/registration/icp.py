"""ICP baselines through Open3D: point-to-point with scaling, point-to-plane, generalized ICP.

Each reports a sigma-like residual in target mm (RMS of closest-point distances of all
source points after alignment) and Open3D's fitness, so that every method shares one table.
Point-to-plane and generalized ICP are rigid: they keep the scale of their start.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

IcpKind = Literal["point", "plane", "gicp"]


@dataclasses.dataclass(frozen=True)
class ICPSettings:
    """Correspondence distance as a fraction of the patch radius; iterations per stage."""

    kind: IcpKind = "point"
    max_distance_frac: float = 0.3
    coarse_iterations: int = 10
    iterations: int = 50
    keep: int = 2
    coarse_source: int = 300        # source points in the coarse stage
    relative_rmse: float = 1e-6
    scale: bool = True              # point-to-point estimates the scale; False: metric cloud


def _pcd(points: np.ndarray, normals: np.ndarray | None = None):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    if normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(np.asarray(normals, float))
    return pcd


def _estimation(kind: IcpKind, scale: bool = True):
    import open3d as o3d

    reg = o3d.pipelines.registration
    if kind == "point":
        return reg.TransformationEstimationPointToPoint(with_scaling=scale)
    if kind == "plane":
        return reg.TransformationEstimationPointToPlane()
    return reg.TransformationEstimationForGeneralizedICP()


def icp(target: np.ndarray, target_normals: np.ndarray, source: np.ndarray,
        T_starts: np.ndarray, *, max_distance_mm: float, settings: ICPSettings,
        seed: int = 0, callback=None):
    """ICP of ``source`` onto ``target`` from each start; the best ``keep`` to convergence.

    Args:
        target: (N, 3) patch points, mm.  target_normals: (N, 3).  source: (M, 3).
        T_starts: (B, 4, 4) target <- source.
        callback: called per stage with (stage, start, T) -- Open3D iterates internally.
    Returns:
        (T (4, 4), iterations, converged, fitness, start index) of the best start.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    tgt = _pcd(target, target_normals)
    src = _pcd(source)
    rng = np.random.default_rng(seed)
    small = _pcd(source if len(source) <= settings.coarse_source else
                 source[rng.choice(len(source), settings.coarse_source, replace=False)])
    if settings.kind == "gicp":
        for p in (src, small, tgt):
            p.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(10))
    est = _estimation(settings.kind, settings.scale)
    run = reg.registration_generalized_icp if settings.kind == "gicp" else reg.registration_icp

    def one(T0, iters, src=src):
        crit = reg.ICPConvergenceCriteria(relative_fitness=1e-7,
                                          relative_rmse=settings.relative_rmse,
                                          max_iteration=iters)
        r = run(src, tgt, max_distance_mm, T0, est, crit)
        T = np.asarray(r.transformation)
        if not np.all(np.isfinite(T)) or abs(np.linalg.det(T[:3, :3])) < 1e-12:
            # Point-to-point with scaling can collapse the scale to nothing and return NaN (it
            # did on one of the accuracy benchmark's clouds): a failed run keeps its start and
            # counts as matching nothing.
            return np.array(T0, float), 0.0, 0.0
        return T, r.fitness, r.inlier_rmse

    coarse = [one(T0, settings.coarse_iterations, small) for T0 in T_starts]
    # Rank the starts by a residual that a collapsing fit cannot game: unmatched points count.
    cost = [rmse * fit + max_distance_mm * (1 - fit) for _, fit, rmse in coarse]
    best = np.argsort(cost)[: settings.keep]
    fine = []
    for b in best:
        T, fit, rmse = one(coarse[b][0], settings.iterations)
        fine.append((rmse * fit + max_distance_mm * (1 - fit), T, fit, int(b)))
        if callback is not None:
            callback("fine", int(b), T)
    _, T, fit, b = min(fine, key=lambda f: f[0])
    return T, settings.coarse_iterations + settings.iterations, True, fit, b

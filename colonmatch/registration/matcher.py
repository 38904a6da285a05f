"""Our default matcher: multi-start CPD, then trimmed ICP against the dense CTC surface.

Why: CPD's sigma mixes the fit with how much of the patch the partial OC view leaves
unexplained, and with free scale it rewards shrinking. The matcher keeps CPD for what it is
good at (a basin-wide alignment from the shared multi-start) and scores each alignment by
a robust residual against the whole colon surface (not the patch: the view may reach
beyond it), measured in the OC cloud's own units and reported in mm at one common scale
(``s_ref``), so that a fit cannot win by shrinking the cloud.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.registration.surface import Surface
from colonmatch.transforms import apply_T, umeyama


@dataclasses.dataclass(frozen=True)
class MatcherSettings:
    cap_mm: float = 2.0             # distances capped here in the cost (robust to outliers)
    trim: float = 0.9               # fraction of closest pairs used in each ICP step
    icp_scale: bool = True          # refine the scale too (False: keep CPD's scale)
    icp_iterations: int = 15
    score_source: int = 400         # source points for refining/scoring every patch
    icp_top: int = 40               # patches refined by ICP (best by the coarse alignment)
    icp_starts: int = 4             # coarse starts refined per patch (2 lost the true one)
    final_top: int = 10             # best patches refined again with every source point
    final_iterations: int = 10
    scale_invariant: bool = True    # cost in source units x s_ref (no reward for shrinking)
    coverage_weight: float = 0.5    # share of the cost from patch points the view leaves bare
    facing_cos: float = 0.2         # a patch point faces the camera: normal . view > this
    raw_starts: bool = True         # also refine from the shared starts, not only CPD's
    raw_top: int = 4                # ... the best this many of them


def surface_icp(surface: Surface, source: np.ndarray, T0: np.ndarray, *,
                settings: MatcherSettings, iterations: int) -> np.ndarray:
    """Trimmed ICP of ``source`` (M, 3) onto ``surface`` from T0 (4, 4); returns T (4, 4)."""
    T = T0.copy()
    s0 = np.cbrt(np.linalg.det(T0[:3, :3]))
    for _ in range(iterations):
        P = apply_T(T, source)
        Q, d = surface.closest(P)
        k = max(int(settings.trim * len(d)), 3)
        idx = np.argpartition(d, k - 1)[:k]
        dT = umeyama(P[idx], Q[idx], with_scale=settings.icp_scale)
        T = dT @ T
    if not settings.icp_scale:     # rigid steps only: keep the starting scale exactly
        R = T[:3, :3] / np.cbrt(np.linalg.det(T[:3, :3]))
        T[:3, :3] = s0 * R
    return T


def surface_cost(surface: Surface, source: np.ndarray, T: np.ndarray, *,
                 settings: MatcherSettings, s_ref: float,
                 patch: np.ndarray | None = None, patch_normals: np.ndarray | None = None,
                 view_dir: np.ndarray | None = None) -> tuple[float, float]:
    """(cost in mm, fitness): RMS of capped distances; fitness = share of the cloud below cap.

    The cloud-to-surface distances say how well the view fits the colon *somewhere*; with
    ``patch`` (K, 3, CTC mm) the cost also holds, with equal weight, the capped distances
    from the patch's points to the aligned cloud: how much of *this* patch the view explains
    (CPD's sigma measures the same, the patch being its data). Without it, the trimmed ICP of
    a neighbouring patch slides onto the polyp and ties with the polyp's own patch (on the
    paper phantom: 0.6098 vs 0.6106 mm, a patch 8 mm away ranked first).

    With ``patch_normals`` (K, 3, into the lumen) and ``view_dir`` (3,, source frame, towards
    the camera), patch points facing away from the camera are left out of that term: the far
    flank of a polyp seen from the side is not in the view, and counting it as unexplained
    ranked a 12.6 mm stalked polyp's own patch last of 370. An alignment that puts the camera
    behind most of the patch (outside the colon) gets the capped term in full.
    """
    from scipy.spatial import cKDTree

    P = apply_T(T, source)
    _, d = surface.closest(P)
    scale = np.cbrt(np.linalg.det(T[:3, :3]))
    unit = s_ref / scale if settings.scale_invariant else 1.0
    d = d * unit
    fitness = float(np.mean(d < settings.cap_mm))
    sq = np.minimum(d, settings.cap_mm) ** 2
    if patch is None or settings.coverage_weight == 0:
        return float(np.sqrt(np.mean(sq))), fitness
    held = patch
    if patch_normals is not None and view_dir is not None:
        facing = patch_normals @ (T[:3, :3] @ view_dir / scale) > settings.facing_cos
        held = patch[facing] if np.mean(facing) >= 0.5 else None
    if held is None:
        sq_back = settings.cap_mm**2
    else:
        d_back = cKDTree(P).query(held)[0] * unit
        sq_back = float(np.mean(np.minimum(d_back, settings.cap_mm) ** 2))
    w = settings.coverage_weight
    return float(np.sqrt((1 - w) * np.mean(sq) + w * sq_back)), fitness

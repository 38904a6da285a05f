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
    raw_top: int = 8                # ... the best this many of them (4 lost a stalked polyp)
    shift_frac: float = 0.25        # final local search: starts shifted this x patch radius ...
    shift_directions: int = 8       # ... in this many directions along the wall (0: none) ...
    shift_scales: tuple[float, ...] = (0.89, 1.12)   # ... and scaled by these factors
    local_rounds: int = 2           # rounds of that search (each from the best so far)


@dataclasses.dataclass(frozen=True)
class PatchView:
    """What the coverage term needs of one patch: its points (K, 3, CTC mm), their normals
    (K, 3, into the lumen) and the cloud's viewing direction (3,, source frame, towards the
    camera; None: every patch point counts)."""

    points: np.ndarray
    normals: np.ndarray
    view_dir: np.ndarray | None


def held_points(pv: PatchView, T: np.ndarray, settings: MatcherSettings) -> np.ndarray | None:
    """The patch points facing the camera of the aligned cloud; None if fewer than half do.

    The far flank of a polyp seen from the side is not in the view; an alignment that puts
    the camera behind most of the patch (outside the colon) holds none of it.
    """
    if pv.view_dir is None:
        return pv.points
    scale = np.cbrt(np.linalg.det(T[:3, :3]))
    facing = pv.normals @ (T[:3, :3] @ pv.view_dir / scale) > settings.facing_cos
    return pv.points[facing] if np.mean(facing) >= 0.5 else None


def local_starts(T: np.ndarray, center: np.ndarray, normal: np.ndarray, *, delta: float,
                 n_shifts: int, scales: tuple[float, ...]) -> list[np.ndarray]:
    """Neighbours of the alignment T (4, 4) for a local search: ``n_shifts`` copies translated
    by ``delta`` (CTC mm) in directions spread over the plane normal to ``normal`` (3,), and
    one copy per factor in ``scales`` scaled about ``center`` (3,, the aligned cloud's centroid)."""
    a = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(normal / np.linalg.norm(normal), a)
    out = []
    for phi in 2 * np.pi * np.arange(n_shifts) / max(n_shifts, 1):
        T0 = T.copy()
        T0[:3, 3] += delta * (np.cos(phi) * a + np.sin(phi) * b)
        out.append(T0)
    for f in scales:
        T0 = T.copy()
        T0[:3, :3] *= f
        T0[:3, 3] = center + f * (T[:3, 3] - center)
        out.append(T0)
    return out


def local_search(surface: Surface, source: np.ndarray, T: np.ndarray, cost: float, cost_fn,
                 normal: np.ndarray, *, settings: MatcherSettings, radius_mm: float) -> np.ndarray:
    """ICP again from neighbours of the alignment T (4, 4) whose ``cost`` is known, keeping
    whichever ends at a lower ``cost_fn(T)``; rounds repeat from the best until none improves.

    Why: a one-sided view's centroid sits off its patch's centroid, so every shared start is
    some mm off, and ICP from there stops in a neighbouring minimum. On the four misses of the
    accuracy benchmark the true patch ended 2.4-5.6 mm and up to 13 % in scale off the
    truth, at a cost above the truth's; with this search all four rank first.
    """
    for _ in range(settings.local_rounds):
        improved = False
        center = apply_T(T, source).mean(0)
        for T0 in local_starts(T, center, normal, delta=settings.shift_frac * radius_mm,
                               n_shifts=settings.shift_directions, scales=settings.shift_scales):
            T1 = surface_icp(surface, source, T0, settings=settings,
                             iterations=settings.icp_iterations)
            c = cost_fn(T1)
            if c < cost:
                cost, T, improved = c, T1, True
        if not improved:
            break
    return T


def surface_icp(surface: Surface, source: np.ndarray, T0: np.ndarray, *,
                settings: MatcherSettings, iterations: int) -> np.ndarray:
    """Trimmed ICP of ``source`` (M, 3) onto ``surface`` from T0 (4, 4); returns T (4, 4).

    (Pulling the cloud over the patch's held points in each step as well, weighted as in
    :func:`surface_cost`, was tried: it changed no rank on the benchmark's misses.)
    """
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
                 patch: PatchView | None = None) -> tuple[float, float]:
    """(cost in mm, fitness): RMS of capped distances; fitness = share of the cloud below cap.

    The cloud-to-surface distances say how well the view fits the colon *somewhere*; with
    ``patch`` the cost also holds, with equal weight, the capped distances from the patch's
    held points (:func:`held_points`) to the aligned cloud: how much of *this* patch the view
    explains (CPD's sigma measures the same, the patch being its data). Without it, the
    trimmed ICP of a neighbouring patch slides onto the polyp and ties with the polyp's own
    patch (on the paper phantom: 0.6098 vs 0.6106 mm, a patch 8 mm away ranked first).
    Counting the hidden flank as unexplained ranked a 12.6 mm stalked polyp's own patch last
    of 370; an alignment whose camera sees less than half of the patch gets the term in full.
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
    held = held_points(patch, T, settings)
    if held is None:
        sq_back = settings.cap_mm**2
    else:
        d_back = cKDTree(P).query(held)[0] * unit
        sq_back = float(np.mean(np.minimum(d_back, settings.cap_mm) ** 2))
    w = settings.coverage_weight
    return float(np.sqrt((1 - w) * np.mean(sq) + w * sq_back)), fitness

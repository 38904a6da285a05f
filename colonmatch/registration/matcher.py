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
from colonmatch.transforms import apply_T, similarity_parts, similarity_scale, umeyama


@dataclasses.dataclass(frozen=True)
class MatcherSettings:
    cap_mm: float = 2.0             # distances capped here in the cost (robust to outliers)
    trim: float = 0.9               # fraction of closest pairs used in each ICP step
    icp_scale: bool = True          # refine the scale too (False: keep CPD's scale)
    icp_iterations: int = 15
    rank_source: int = 150          # source points for ranking the starts as they stand
    score_source: int = 400         # source points for refining/scoring every patch
    icp_top: int = 40               # patches refined by ICP (best by the coarse alignment)
    icp_starts: int = 4             # coarse starts refined per patch (2 lost the true one)
    icp_rank_after: int = 5         # ICP steps before a patch's starts are ranked again ...
    icp_keep: int = 6               # ... and the best this many run the rest (0: all do)
    final_top: int = 10             # best patches refined again with every source point
    final_iterations: int = 10
    scale_invariant: bool = True    # cost in source units x s_ref (no reward for shrinking)
    coverage_weight: float = 0.5    # share of the cost from patch points the view leaves bare
    facing_cos: float = 0.2         # a patch point faces the camera: normal . view > this
    outside_weight: float = 1.0     # cap^2 per share of the registered scope positions that
                                    # fall outside the lumen (needs the cameras and a mesh)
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
    scale = similarity_scale(T)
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


def local_search(surface: Surface, source: np.ndarray, T: np.ndarray, cost: np.ndarray,
                 cost_fn, normals: np.ndarray, *, settings: MatcherSettings,
                 radius_mm: float) -> np.ndarray:
    """ICP again from neighbours of each alignment T (P, 4, 4) whose ``cost`` (P,) is known,
    keeping whichever ends at a lower cost; rounds repeat from the best until none improves.
    ``cost_fn(owner, Ts)`` gives the costs (N,) of alignments Ts (N, 4, 4) on the problems
    ``owner`` (N,) (indices into T); ``normals`` (P, 3) are the patch normals. Every problem
    is independent: the batch only shares the surface queries.

    Why: a one-sided view's centroid sits off its patch's centroid, so every shared start is
    some mm off, and ICP from there stops in a neighbouring minimum. On the four misses of the
    accuracy benchmark the true patch ended 2.4-5.6 mm and up to 13 % in scale off the
    truth, at a cost above the truth's; with this search all four rank first.
    """
    T, cost = np.array(T, float), np.array(cost, float)
    active = np.arange(len(T))
    for _ in range(settings.local_rounds):
        if not len(active):
            break
        centers = apply_T(T[active], source).mean(1)
        starts = [local_starts(T[j], c, normals[j], delta=settings.shift_frac * radius_mm,
                               n_shifts=settings.shift_directions, scales=settings.shift_scales)
                  for j, c in zip(active, centers, strict=True)]
        owner = np.repeat(active, [len(x) for x in starts])
        if not len(owner):
            break
        T1 = surface_icp(surface, source, np.concatenate(starts), settings=settings,
                         iterations=settings.icp_iterations)
        c1 = cost_fn(owner, T1)
        improved = []
        for j in active:
            k = np.flatnonzero(owner == j)
            b = k[np.argmin(c1[k])]             # the first of equal costs, as one at a time
            if c1[b] < cost[j]:
                cost[j], T[j] = c1[b], T1[b]
                improved.append(j)
        active = np.array(improved, int)
    return T


def surface_icp(surface: Surface, source: np.ndarray, T0: np.ndarray, *,
                settings: MatcherSettings, iterations: int) -> np.ndarray:
    """Trimmed ICP of ``source`` (M, 3) onto ``surface`` from each T0 (B, 4, 4): (B, 4, 4).

    The B fits are independent; each step queries the surface once for all of them.
    (Pulling the cloud over the patch's held points in each step as well, weighted as in
    :func:`surface_cost`, was tried: it changed no rank on the benchmark's misses.)
    """
    T = np.array(T0, float)
    s0 = similarity_scale(T)
    k = max(int(settings.trim * len(source)), 3)
    for _ in range(iterations):
        P = apply_T(T, source)                                  # (B, M, 3)
        Q, d = surface.closest(P)
        idx = np.argpartition(d, k - 1, axis=1)[:, :k, None]
        dT = umeyama(np.take_along_axis(P, idx, 1), np.take_along_axis(Q, idx, 1),
                     with_scale=settings.icp_scale)
        T = dT @ T
    if not settings.icp_scale:     # rigid steps only: keep the starting scale exactly
        _, R, _ = similarity_parts(T)
        T[:, :3, :3] = s0[:, None, None] * R
    return T


def surface_cost(surface: Surface, source: np.ndarray, T: np.ndarray, *,
                 settings: MatcherSettings, s_ref: float,
                 patches: list[PatchView] | None = None,
                 cameras: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(cost in mm, fitness), each (B,), of the alignments T (B, 4, 4): RMS of capped
    distances; fitness = share of the cloud below cap.

    The cloud-to-surface distances say how well the view fits the colon *somewhere*; with
    ``patches`` (B,) the cost also holds, with equal weight, the capped distances from each
    patch's held points (:func:`held_points`) to the aligned cloud: how much of *this* patch
    the view explains (CPD's sigma measures the same, the patch being its data). Without it,
    the trimmed ICP of a neighbouring patch slides onto the polyp and ties with the polyp's
    own patch (on the paper phantom: 0.6098 vs 0.6106 mm, a patch 8 mm away ranked first).
    Counting the hidden flank as unexplained ranked a 12.6 mm stalked polyp's own patch last
    of 370; an alignment whose camera sees less than half of the patch gets the term in full.

    ``cameras`` (C, 3): the scope's positions in the source frame (the tracked or given
    poses of the frames the cloud came from). The scope was inside the colon, so an
    alignment that puts a share f of them outside the lumen adds ``outside_weight`` cap^2 f
    to the mean square. With a free scale (tracked poses) every one of the suite's five
    tracked misses won by blowing the cloud up 1.13-2.7x onto a wall, fold or other polyp,
    which put 16-78 % of the scope positions outside the colon; at every true polyp patch
    all of them (or 31 of 32) were inside.
    """
    from scipy.spatial import cKDTree

    P = apply_T(T, source)                                      # (B, M, 3)
    _, d = surface.closest(P)
    scale = similarity_scale(T)
    unit = s_ref / scale if settings.scale_invariant else np.ones(len(T))
    d = d * unit[:, None]
    fitness = np.mean(d < settings.cap_mm, axis=1)
    sq = np.mean(np.minimum(d, settings.cap_mm) ** 2, axis=1)
    out_sq = np.zeros(len(T))
    if cameras is not None and len(cameras) and settings.outside_weight > 0:
        inside = surface.inside(apply_T(T, cameras))
        if inside is not None:
            out_sq = settings.outside_weight * settings.cap_mm**2 * np.mean(~inside, axis=1)
    if patches is None or settings.coverage_weight == 0:
        return np.sqrt(sq + out_sq), fitness
    sq_back = np.full(len(T), settings.cap_mm**2)
    for b, pv in enumerate(patches):
        held = held_points(pv, T[b], settings)
        if held is not None:
            d_back = cKDTree(P[b]).query(held)[0] * unit[b]
            sq_back[b] = np.mean(np.minimum(d_back, settings.cap_mm) ** 2)
    w = settings.coverage_weight
    return np.sqrt((1 - w) * sq + w * sq_back + out_sq), fitness

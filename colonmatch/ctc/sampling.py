"""Even (Poisson-disk) samples on a triangle mesh: the patch points and the centre candidates.

Dense uniform candidates (area-weighted), then a maximal independent set of the graph "closer
than ``spacing_mm``" chosen by random priority (Luby's rounds, vectorised): no two samples are
closer than ``spacing_mm`` and no gap can take another one, so density is even on every part
and orientation of the wall (a voxel grid would not be: up to sqrt(3) denser on diagonals).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

# Candidates per spacing^2 of area; about 3 pi neighbours each, enough for a maximal set.
CANDIDATES_PER_CELL = 3.0


@dataclasses.dataclass(frozen=True)
class SurfaceSamples:
    """Samples on the mesh: ``points_mm`` (N, 3), unit ``normals`` (N, 3) into the lumen,
    ``triangles`` (N,) the face each lies on."""

    points_mm: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray


def poisson_disk_samples(vertices: np.ndarray, faces: np.ndarray, vertex_normals: np.ndarray, *,
                         spacing_mm: float, rng: np.random.Generator) -> SurfaceSamples:
    """Sample (V, 3) ``vertices`` / (F, 3) ``faces`` at Poisson-disk radius ``spacing_mm``."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    n_cand = max(int(np.ceil(CANDIDATES_PER_CELL * area.sum() / spacing_mm ** 2)), 1)
    face = np.searchsorted(np.cumsum(area) / area.sum(), rng.random(n_cand)).clip(0, len(faces) - 1)
    # Uniform barycentric coordinates (sqrt trick).
    r1, r2 = np.sqrt(rng.random(n_cand)), rng.random(n_cand)
    bary = np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], -1)
    points = np.einsum("nk,nkd->nd", bary, tri[face])
    normals = np.einsum("nk,nkd->nd", bary, vertex_normals[faces[face]])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    keep = _maximal_independent_set(points, spacing_mm, rng)
    return SurfaceSamples(points_mm=points[keep], normals=normals[keep], triangles=face[keep])


def _maximal_independent_set(points: np.ndarray, radius: float, rng: np.random.Generator) -> np.ndarray:
    """Indices of a maximal set of ``points`` with pairwise distance >= ``radius``."""
    n = len(points)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    src = np.concatenate([pairs[:, 0], pairs[:, 1]])
    dst = np.concatenate([pairs[:, 1], pairs[:, 0]])
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    indptr = np.searchsorted(src, np.arange(n + 1))
    has_nb = indptr[1:] > indptr[:-1]
    priority = rng.permutation(n).astype(np.int64)
    alive = np.ones(n, bool)
    chosen = np.zeros(n, bool)
    while alive.any():
        # A live point wins when no live neighbour has a higher priority.
        p_live = np.where(alive, priority, -1)
        nb_max = np.full(n, -1, np.int64)
        if len(dst):
            # A -1 sentinel keeps every segment whole: clipping the start indices to the last
            # element instead cut the final element off the last point's segment.
            red = np.maximum.reduceat(np.append(p_live[dst], -1), indptr[:-1])
            nb_max[has_nb] = red[has_nb]
        win = alive & (priority > nb_max)
        chosen |= win
        alive &= ~win
        lost = np.zeros(n, bool)
        lost[dst[win[src]]] = True
        alive &= ~lost
    return np.flatnonzero(chosen)

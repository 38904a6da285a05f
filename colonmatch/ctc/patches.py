"""Patch centres spread evenly over the wall, and geodesic patches around them.

Centres: farthest-point sampling over the even surface samples, started from the annotated
polyps so that each polyp is a centre and the rest fill the wall around them. Patches: the
samples within ``radius_mm`` of the centre along the surface (Dijkstra over mesh edges), not
in a Euclidean ball, which would reach across a fold to the wall behind it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from colonmatch.ctc.sampling import SurfaceSamples

# Sources per Dijkstra call: each call returns a (chunk, V) distance array.
DIJKSTRA_CHUNK = 32
# Mesh vertices a sample takes its distance from.
SAMPLE_VERTICES = 3


@dataclasses.dataclass(frozen=True)
class Patches:
    """Patches as CSR rows into the samples.

    Attributes:
        anchors_mm: (P, 3) the surface point each patch grows from.
        sample_index: (sum n_i,) indices into the samples, patch after patch.
        geodesic_mm: (sum n_i,) each point's distance from its patch's anchor along the wall.
        offsets: (P + 1,) row ``i`` is ``sample_index[offsets[i]:offsets[i + 1]]``.
    """

    anchors_mm: np.ndarray
    sample_index: np.ndarray
    geodesic_mm: np.ndarray
    offsets: np.ndarray


def farthest_point_centres(points_mm: np.ndarray, fixed_mm: np.ndarray, n_total: int) -> np.ndarray:
    """Indices of ``n_total - len(fixed_mm)`` of the (N, 3) ``points_mm``, farthest-point order.

    ``fixed_mm`` (K, 3) are centres already placed (the polyps): the new ones keep away from
    them as from each other. Deterministic: without fixed centres it starts at point 0 (the
    samples come in seeded random order).
    """
    n_new = n_total - len(fixed_mm)
    if n_new <= 0:
        return np.zeros(0, int)
    if n_new > len(points_mm):
        raise ValueError(f"{n_total} patches asked for but the wall holds {len(points_mm)} samples")
    pts = points_mm.astype(np.float64)
    if len(fixed_mm):
        d2 = cKDTree(fixed_mm).query(pts)[0] ** 2
        first = int(np.argmax(d2))
    else:
        first = 0
        d2 = np.full(len(pts), np.inf)
    chosen = [first]
    d2 = np.minimum(d2, np.sum((pts - pts[first]) ** 2, axis=1))
    for _ in range(n_new - 1):
        nxt = int(np.argmax(d2))
        chosen.append(nxt)
        np.minimum(d2, np.sum((pts - pts[nxt]) ** 2, axis=1), out=d2)
    return np.asarray(chosen)


def edge_graph(vertices: np.ndarray, faces: np.ndarray):
    """Sparse (V, V) graph of mesh edges, and of the diagonals across each edge's two faces,
    weighted by their length in mm.

    Paths along edges alone zig-zag (about 7 % too long on a regular mesh); the diagonal across
    two faces that share an edge lies on the surface where they are nearly flat and brings the
    error to about 2-3 %.
    """
    n = len(vertices)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    opposite = np.concatenate([faces[:, 2], faces[:, 0], faces[:, 1]])
    # One int64 key per undirected edge: sorting keys is much faster than unique rows.
    key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
    order = np.argsort(key, kind="stable")
    key_sorted = key[order]
    new_edge = np.concatenate([[True], key_sorted[1:] != key_sorted[:-1]])
    edges = np.stack([key_sorted[new_edge] // n, key_sorted[new_edge] % n], -1)
    # Faces sharing an edge are neighbours in key order: their opposite corners make a diagonal.
    shared = np.flatnonzero(key_sorted[1:] == key_sorted[:-1])
    diagonals = np.stack([opposite[order[shared]], opposite[order[shared + 1]]], -1)
    pairs = np.concatenate([edges, diagonals])
    w = np.linalg.norm(vertices[pairs[:, 0]] - vertices[pairs[:, 1]], axis=1)
    g = coo_matrix((np.concatenate([w, w]), (np.concatenate([pairs[:, 0], pairs[:, 1]]),
                                             np.concatenate([pairs[:, 1], pairs[:, 0]]))), shape=(n, n))
    return g.tocsr(), float(w.max())


def geodesic_patches(vertices: np.ndarray, faces: np.ndarray, samples: SurfaceSamples,
                     anchors_mm: np.ndarray, radius_mm: float) -> Patches:
    """The samples within ``radius_mm`` (along the wall) of each (P, 3) anchor.

    Distances are Dijkstra's over the graph of :func:`edge_graph` of the (V, 3) / (F, 3) mesh
    (2-3 % too long), with each anchor a node joined to its ``SAMPLE_VERTICES`` nearest
    vertices by straight steps; a sample's distance is likewise the smallest over its nearest
    vertices of (vertex distance + straight step). The mesh may be coarser than the one the
    samples came from: it only carries distances.
    """
    graph, max_edge = edge_graph(vertices, faces)
    vtree = cKDTree(vertices)
    n_v, n_a = len(vertices), len(anchors_mm)
    a_step, a_near = vtree.query(anchors_mm, k=SAMPLE_VERTICES)         # (P, k)
    a_step = np.maximum(a_step, 1e-9)        # sparse sums drop zeros, and with them the edge
    rows = np.repeat(np.arange(n_v, n_v + n_a), SAMPLE_VERTICES)
    extra = coo_matrix((np.concatenate([a_step.ravel(), a_step.ravel()]),
                        (np.concatenate([rows, a_near.ravel()]), np.concatenate([a_near.ravel(), rows]))),
                       shape=(n_v + n_a, n_v + n_a))
    graph = _pad(graph, n_a) + extra.tocsr()
    source = np.arange(n_v, n_v + n_a)
    step, near = vtree.query(samples.points_mm, k=SAMPLE_VERTICES)      # (N, k)
    # Geodesic >= Euclidean: only samples in the Euclidean ball can be in the patch.
    candidates = cKDTree(samples.points_mm).query_ball_point(anchors_mm, radius_mm + 1e-9)
    index, dist, offsets = [], [], [0]
    for start in range(0, len(anchors_mm), DIJKSTRA_CHUNK):
        chunk = source[start:start + DIJKSTRA_CHUNK]
        # The graph is symmetric: directed=True gives the same distances without the transpose.
        d_vertex = dijkstra(graph, directed=True, indices=chunk, limit=radius_mm + 2 * max_edge)
        for row, i in enumerate(range(start, start + len(chunk))):
            cand = np.asarray(candidates[i], np.int64)
            d = np.min(d_vertex[row][near[cand]] + step[cand], axis=1)
            inside = d <= radius_mm
            index.append(cand[inside])
            dist.append(d[inside])
            offsets.append(offsets[-1] + int(np.count_nonzero(inside)))
    return Patches(anchors_mm=np.asarray(anchors_mm, float), sample_index=np.concatenate(index),
                   geodesic_mm=np.concatenate(dist), offsets=np.asarray(offsets, np.int64))


def _pad(graph, n_extra: int):
    """The (V, V) CSR graph as (V + n_extra) square, the new nodes unconnected."""
    n = graph.shape[0] + n_extra
    indptr = np.concatenate([graph.indptr, np.full(n_extra, graph.indptr[-1])])
    return csr_matrix((graph.data, graph.indices, indptr), shape=(n, n))

"""Patch labels: ``polyp`` (an annotated polyp's own patch), ``fold`` or ``wall``.

Folds come from the annotations when they list them (a phantom's truth.json: a fold is a
ridge across the colon at arc length ``s_mm`` along the centreline, spanning an arc around
``center``); otherwise from shape: a haustral fold's crest bends away from the lumen, which the
tube wall never does (seen from inside it is concave or flat).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from colonmatch.ctc.annotations import Annotations
from colonmatch.ctc.settings import CTCSettings

# Half the angular span of a fold around the colon (folds are crescents of 90-125 degrees).
FOLD_HALF_SPAN_DEG = 50.0
# Neighbourhood of a centre for the curvature fit (mm): about a fold's crest width.
CURVATURE_RADIUS_MM = 4.0


def label_patches(anchors_mm: np.ndarray, vertices: np.ndarray, vertex_normals: np.ndarray,
                  polyp_ids: np.ndarray, annotations: Annotations | None, *,
                  settings: CTCSettings = CTCSettings()) -> np.ndarray:
    """(P,) labels for patches anchored at (P, 3) ``anchors_mm`` on the mesh (V, 3) ``vertices``
    with unit ``vertex_normals`` into the lumen; ``polyp_ids`` (P,) is -1 for no polyp."""
    labels = np.full(len(anchors_mm), "wall", dtype="<U8")
    if annotations is not None and annotations.folds and annotations.centerline_mm is not None:
        fold = _on_annotated_fold(anchors_mm, annotations, settings.fold_match_mm)
    else:
        # The mesh, not the patch points: it is denser than any patch resampling.
        near = cKDTree(vertices).query_ball_point(anchors_mm, CURVATURE_RADIUS_MM)
        kmin = np.array([_min_curvature(vertices[n], vertex_normals[n], a) for n, a in zip(near, anchors_mm,
                                                                                          strict=True)])
        fold = kmin < -settings.fold_curvature_per_mm
    labels[fold] = "fold"
    labels[polyp_ids >= 0] = "polyp"
    return labels


def tube_coordinates(points_mm: np.ndarray, centerline_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length (N,) along the (K, 3) centreline and unit radial direction (N, 3) of points."""
    seg = np.linalg.norm(np.diff(centerline_mm, axis=0), axis=1)
    s_k = np.concatenate([[0.0], np.cumsum(seg)])
    tangent = np.gradient(centerline_mm, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    _, k = cKDTree(centerline_mm).query(points_mm)
    d = points_mm - centerline_mm[k]
    along = np.einsum("ij,ij->i", d, tangent[k])
    radial = d - along[:, None] * tangent[k]
    radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-12)
    return s_k[k] + along, radial


def _on_annotated_fold(anchors_mm: np.ndarray, ann: Annotations, match_mm: float) -> np.ndarray:
    s_p, dir_p = tube_coordinates(anchors_mm, ann.centerline_mm)
    centres = np.array([f.center_mm for f in ann.folds])
    _, dir_f = tube_coordinates(centres, ann.centerline_mm)
    s_f = np.array([f.s_mm for f in ann.folds])
    near_s = np.abs(s_p[:, None] - s_f[None]) <= match_mm
    cos_max = np.cos(np.radians(FOLD_HALF_SPAN_DEG))
    near_angle = dir_p @ dir_f.T >= cos_max
    return np.any(near_s & near_angle, axis=1)


def _min_curvature(points: np.ndarray, normals: np.ndarray, centre: np.ndarray) -> float:
    """Smaller principal curvature (1/mm) at ``centre``, positive when bending towards the lumen.

    Fits h = a x^2 + b xy + c y^2 + d x + e y + f to the (n, 3) surface ``points`` around it in
    the frame of their mean normal; the Hessian [[2a, b], [b, 2c]] gives the curvatures.
    """
    if len(points) < 12:
        return 0.0
    p, n = np.asarray(points, float), np.asarray(normals, float)
    z = n.mean(0)
    z /= np.linalg.norm(z)
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    q = p - centre
    u, v, h = q @ x, q @ y, q @ z
    A = np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], -1)
    a, b, c, *_ = np.linalg.lstsq(A, h, rcond=None)[0]
    return float(np.linalg.eigvalsh(np.array([[2 * a, b], [b, 2 * c]]))[0])

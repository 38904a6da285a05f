"""σ per mesh vertex, interpolated from the patch scores.

Each vertex takes an inverse-distance weighted mean of the σ of its ``k`` nearest patch
centres (Shepard weights ``1 / d**power``), so the value is continuous over the wall and
equals a patch's σ at its centre. One rule for everything that paints σ on the colon: the
viewer's heatmap (``viewer.colors``) and the score folder's VTK model
(:mod:`colonmatch.scoring.exports`).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Interpolation:
    """Sparse patch → vertex weights: vertex ``v`` = Σ_j weight[v, j] · value[index[v, j]].

    Attributes:
        index: (V, k) int32 patch indices.
        weight: (V, k) float32 weights, each row summing to 1.
    """

    index: np.ndarray
    weight: np.ndarray

    def __call__(self, values: np.ndarray) -> np.ndarray:
        """(P,) patch values → (V,) vertex values; NaN patches are left out of the mean."""
        vals = np.asarray(values, np.float64)[self.index]
        w = np.where(np.isfinite(vals), self.weight.astype(np.float64), 0.0)
        total = w.sum(1)
        out = np.einsum("vk,vk->v", w, np.nan_to_num(vals)) / np.where(total > 0, total, 1.0)
        return np.where(total > 0, out, np.nan)


def patch_interpolation(vertices: np.ndarray, centers: np.ndarray, *, k: int = 4,
                        power: float = 2.0) -> Interpolation:
    """Inverse-distance weights from the ``k`` nearest patch centres to every vertex.

    Args:
        vertices: (V, 3) mesh vertices.
        centers: (P, 3) patch centres, same frame.
        k: neighbours per vertex (capped at P).
        power: Shepard exponent; higher gives flatter cells around each centre.
    """
    from scipy.spatial import cKDTree

    k = max(1, min(k, len(centers)))
    d, idx = cKDTree(np.asarray(centers, np.float64)).query(np.asarray(vertices, np.float64), k=k)
    d, idx = d.reshape(len(vertices), k), idx.reshape(len(vertices), k)
    w = 1.0 / np.maximum(d, 1e-6) ** power
    w /= w.sum(1, keepdims=True)
    return Interpolation(idx.astype(np.int32), w.astype(np.float32))

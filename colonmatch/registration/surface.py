"""Closest points on the dense CTC surface: the colon mesh, or the patch points if no mesh."""

from __future__ import annotations

import numpy as np

from colonmatch.ctc.mesh import ColonMesh


class Surface:
    """Closest-point queries against the colon mesh (:class:`ColonMesh`) or a point set
    (KD-tree).

    Args:
        mesh: the colon as a :class:`ColonMesh` or an open3d.geometry.TriangleMesh, CT mm;
            or None.
        points: (K, 3) fallback surface samples (e.g. every patch point) when no mesh.
    """

    def __init__(self, mesh=None, points: np.ndarray | None = None):
        self.mesh: ColonMesh | None = None
        self._tree = None
        if isinstance(mesh, ColonMesh):
            self.mesh = mesh
        elif mesh is not None and len(mesh.triangles):
            self.mesh = ColonMesh.from_open3d(mesh)
        if self.mesh is not None:
            # Built here, on the caller's thread before any worker starts: never inside a
            # worker's Open3D thread limit (the ICP baselines set one, process-wide).
            self.mesh.build()
            return
        if points is not None:
            from scipy.spatial import cKDTree

            self._points = np.asarray(points, float)
            self._tree = cKDTree(self._points)
        else:
            raise ValueError("Surface needs a mesh or points")

    def closest(self, P: np.ndarray, *, chunk: int = 65536) -> tuple[np.ndarray, np.ndarray]:
        """Closest surface points (..., 3) and distances (...) for query points P (..., 3)."""
        if self.mesh is not None:
            return self.mesh.closest_points(P, chunk=chunk)
        P = np.asarray(P, float)
        _, idx = self._tree.query(P.reshape(-1, 3))
        Q = self._points[idx].reshape(P.shape)
        return Q, np.linalg.norm(Q - P, axis=-1)

    def inside(self, P: np.ndarray) -> np.ndarray | None:
        """Whether each point P (..., 3) lies inside the closed colon mesh, the lumen (...);
        None without a mesh (a point surface has no inside)."""
        return None if self.mesh is None else self.mesh.inside(P)

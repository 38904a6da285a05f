"""Closest points on the dense CTC surface: the colon mesh, or the patch points if no mesh."""

from __future__ import annotations

import numpy as np


class Surface:
    """Closest-point queries against a mesh (Open3D RaycastingScene) or a point set (KD-tree).

    Args:
        mesh: open3d.geometry.TriangleMesh in CT mm, or None.
        points: (K, 3) fallback surface samples (e.g. every patch point) when no mesh.
    """

    def __init__(self, mesh=None, points: np.ndarray | None = None):
        self._scene = None
        self._tree = None
        if mesh is not None and len(mesh.triangles):
            import open3d as o3d

            self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        elif points is not None:
            from scipy.spatial import cKDTree

            self._points = np.asarray(points, float)
            self._tree = cKDTree(self._points)
        else:
            raise ValueError("Surface needs a mesh or points")

    def closest(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest surface points (M, 3) and distances (M,) for query points P (M, 3)."""
        if self._scene is not None:
            import open3d as o3d

            ans = self._scene.compute_closest_points(
                o3d.core.Tensor(np.asarray(P, np.float32)))
            Q = ans["points"].numpy().astype(float)
        else:
            _, idx = self._tree.query(P)
            Q = self._points[idx]
        return Q, np.linalg.norm(Q - P, axis=1)

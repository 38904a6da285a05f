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

    def closest(self, P: np.ndarray, *, chunk: int = 65536) -> tuple[np.ndarray, np.ndarray]:
        """Closest surface points (..., 3) and distances (...) for query points P (..., 3).

        One query per ``chunk`` points: Open3D holds the GIL but spreads a query over the
        cores, so one large call beats many small ones on threads (2.3 against 6 us per
        point at 400 points a call, on a 243k-triangle colon); the chunks keep a signal's
        wait short.
        """
        P = np.asarray(P, float)
        flat = P.reshape(-1, 3)
        if self._scene is not None:
            import open3d as o3d

            Q = np.empty_like(flat)
            for a in range(0, len(flat), chunk):
                ans = self._scene.compute_closest_points(
                    o3d.core.Tensor(flat[a:a + chunk].astype(np.float32)))
                Q[a:a + chunk] = ans["points"].numpy()
        else:
            _, idx = self._tree.query(flat)
            Q = self._points[idx]
        Q = Q.reshape(P.shape)
        return Q, np.linalg.norm(Q - P, axis=-1)

    def inside(self, P: np.ndarray) -> np.ndarray | None:
        """Whether each point P (..., 3) lies inside the closed colon mesh, the lumen (...);
        None without a mesh (a point surface has no inside)."""
        if self._scene is None:
            return None
        import open3d as o3d

        flat = np.asarray(P, np.float32).reshape(-1, 3)
        sd = self._scene.compute_signed_distance(o3d.core.Tensor(flat)).numpy()
        return (sd < 0).reshape(np.shape(P)[:-1])

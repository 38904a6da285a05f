"""Which patch a click on the colon wall means: viser sends the ray, the server finds the hit."""

from __future__ import annotations

import numpy as np


class MeshPicker:
    """Ray casting on the colon mesh (Open3D ``RaycastingScene``, built on the first click).

    Args:
        vertices: (V, 3) mesh vertices, CT mm.
        faces: (F, 3) vertex indices.
        centers_mm: (P, 3) patch centres; a hit picks the nearest.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, centers_mm: np.ndarray):
        self.vertices, self.faces, self.centers_mm = vertices, faces, centers_mm
        self._scene = None

    def hit(self, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
        """The first point where the ray meets the colon wall, or None if it misses."""
        import open3d as o3d

        if self._scene is None:
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                                o3d.core.Tensor(self.faces.astype(np.uint32)))
            self._scene = scene
        origin, direction = np.asarray(origin, float), np.asarray(direction, float)
        ray = o3d.core.Tensor(np.concatenate([origin, direction])[None].astype(np.float32))
        t = float(self._scene.cast_rays(ray)["t_hit"].numpy()[0])
        return origin + t * direction if np.isfinite(t) else None

    def patch(self, origin: np.ndarray, direction: np.ndarray) -> int | None:
        """The patch whose centre is nearest to the ray's hit, or None if it misses."""
        p = self.hit(origin, direction)
        return None if p is None else int(np.argmin(np.linalg.norm(self.centers_mm - p, axis=1)))

"""Which patch a click on the colon wall means: viser sends the ray, the server finds the hit."""

from __future__ import annotations

import numpy as np

from colonmatch.ctc.mesh import ColonMesh


class MeshPicker:
    """Ray casting on the colon (its :class:`colonmatch.ctc.mesh.ColonMesh`, whose scene is
    built on the first query and shared with the residuals and the virtual endoscopy).

    Args:
        mesh: the colon, CT mm.
        centers_mm: (P, 3) patch centres; a hit picks the nearest.
    """

    def __init__(self, mesh: ColonMesh, centers_mm: np.ndarray):
        self.mesh, self.centers_mm = mesh, centers_mm

    def hit(self, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
        """The first point where the ray meets the colon wall, or None if it misses."""
        return self.mesh.first_hit(origin, direction)

    def patch(self, origin: np.ndarray, direction: np.ndarray) -> int | None:
        """The patch whose centre is nearest to the ray's hit, or None if it misses."""
        p = self.hit(origin, direction)
        return None if p is None else int(np.argmin(np.linalg.norm(self.centers_mm - p, axis=1)))

"""The phantom's colonoscope: its painted wall under the scope's light.

The light model, the ray casting and the camera response are :mod:`colonmatch.render.scope`'s
(the viewer's virtual endoscopy uses the same); this module gives them the phantom's wall:
the painted texture's albedo and the smooth vertex normals at each hit.
"""

from __future__ import annotations

import numpy as np

from colonmatch.ctc.mesh import ColonMesh
from colonmatch.phantom.geometry import WallMesh
from colonmatch.phantom.texture import Texture
from colonmatch.render.scope import LightSettings, ScopeRenderer, WallHits


class PaintedWall:
    """The phantom wall's look at ray hits (a :data:`colonmatch.render.scope.Appearance`):
    the texture at the hits' (s, θ) and the vertex normals, both interpolated over the
    triangle's corners."""

    def __init__(self, mesh: WallMesh, texture: Texture):
        self.mesh, self.texture = mesh, texture
        self._corner_normals = mesh.vertex_normals[mesh.triangles].astype(np.float32)

    def __call__(self, hits: WallHits) -> tuple[np.ndarray, np.ndarray]:
        """(albedo (n, 3) float32, normals (n, 3) float32, not unit) at the hits."""
        fid = hits.face_ids
        u, v = hits.uv[:, :1], hits.uv[:, 1:]
        w0 = 1.0 - u - v

        def interp(corners):  # barycentric interpolation of per-corner data (F, 3, C)
            c = corners[fid]
            return w0 * c[:, 0] + u * c[:, 1] + v * c[:, 2]

        st = interp(self.mesh.corner_st)
        return self.texture.sample(st[:, 0], st[:, 1]), interp(self._corner_normals)


def wall_renderer(mesh: WallMesh, light: LightSettings = LightSettings()) -> ScopeRenderer:
    """The scope renderer of the phantom's wall, its ray-casting scene built now (on the
    caller's thread, before the field renderers start)."""
    wall = ColonMesh(mesh.vertices_mm, mesh.triangles, mesh.vertex_normals)
    wall.build()
    return ScopeRenderer(wall, light)

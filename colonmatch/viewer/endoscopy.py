"""Virtual endoscopy: the CTC colon seen from the registered OC camera.

For a frame ``j`` of the sweep (:mod:`colonmatch.viewer.sweep`) and a patch's transform
``T_ct_oc`` (a similarity, from ``score/transforms.npz``), the OC camera ``T_oc_cam[j]``
(recon/poses.txt) placed in CT is :func:`colonmatch.transforms.registered_camera`;
:class:`VirtualEndoscope` ray casts the CTC colon mesh from it (Open3D ``RaycastingScene``,
server side) with the scope's own light (:mod:`colonmatch.render.scope`, the phantom's), so
that the rendering looks like the frame the reconstruction saw. Where the registration is right the two line up
(:mod:`colonmatch.viewer.lineup`). No viser import here: the GUI wires these.

Everything is in CT physical mm (LPS) unless a name says otherwise; cameras follow OpenCV
(x right, y down, z forward), as the reconstruction's poses do.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.ctc.mesh import ColonMesh
from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics
from colonmatch.phantom.texture import BASE_RGB
from colonmatch.render.scope import (
    SHADINGS,
    LightSettings,
    ScopeRenderer,
    Shading,
    WallHits,
    auto_gain,
    expose,
    vignette,
)
from colonmatch.viewer.glb import srgb_to_linear

__all__ = ["SHADINGS", "VIEWER_LIGHT", "Rendering", "VirtualEndoscope", "interpolate"]

# The phantom's light without its highlights (and the renderer adds no noise): they are not
# geometry, and a registration is judged by the geometry.
VIEWER_LIGHT = LightSettings(specular=0.0)
_SRGB_TO_LINEAR = srgb_to_linear(np.arange(256) / 255.0).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class Rendering:
    """One virtual-endoscopy image.

    Attributes:
        image_rgb: (H, W, 3) uint8, black where no wall is hit.
        depth_mm: (H, W) float32 z-depth along the camera's axis, NaN where no wall is hit.
        normals: (H, W, 3) float32 unit wall normals (CT frame, as the mesh's), NaN off the wall.
        hit: (H, W) bool, where a ray hit the wall.
        shading: (H, W) float32 irradiance × cos(incidence) before vignetting and gain (0 off
            the wall): the geometry's share of the brightness, without colours.
    """

    image_rgb: np.ndarray
    depth_mm: np.ndarray
    normals: np.ndarray
    hit: np.ndarray
    shading: np.ndarray


class VirtualEndoscope:
    """Ray casts the CTC colon from registered cameras, under the scope's light.

    The mesh's ``RaycastingScene`` is built once (:class:`colonmatch.ctc.mesh.ColonMesh`,
    shared with picking and residuals); rays per intrinsics are cached. ``render`` may be
    called from several threads: Open3D's cast releases the GIL and holds no per-call state.

    Args:
        mesh: the colon, CT mm; its vertex normals (when it has them) are interpolated over
            each triangle for smooth shading, else the triangles' own normals (faceted).
        light: the scope's light (:data:`VIEWER_LIGHT`: the phantom's, without highlights).
        albedo_rgb: linear albedo of plain shading (the phantom's pink mucosa base).
    """

    def __init__(self, mesh: ColonMesh, *, light: LightSettings = VIEWER_LIGHT,
                 albedo_rgb: np.ndarray = BASE_RGB):
        self.mesh, self.light = mesh, light
        self.albedo_rgb = np.asarray(albedo_rgb, np.float32)
        self.renderer = ScopeRenderer(mesh, light)

    def render(self, T_ct_cam: np.ndarray, intrinsics: Intrinsics, *,
               vertex_rgb: np.ndarray | None = None, shading: Shading = "headlight") -> Rendering:
        """The colon as the camera ``T_ct_cam`` sees it.

        Two-sided: a camera a wrong registration puts outside the colon still sees the wall,
        from behind, instead of a black frame that says nothing.

        Args:
            T_ct_cam: (4, 4) camera → CT (rigid: :func:`colonmatch.transforms.registered_camera`).
            intrinsics: the frame's (the processed frames' for a side-by-side).
            vertex_rgb: (V, 3) uint8 sRGB per-vertex colours (the σ heatmap), interpolated
                barycentrically over the hit triangle and lit like albedo; None = plain mucosa.
            shading: ``headlight``: the scope's light, the wall darkens with distance and
                towards the frame's edges as in the real frame; ``flat``: cos(incidence) only,
                no falloff or vignetting, so far wall stays readable (for the σ colours).
        """
        if shading not in SHADINGS:
            raise InputError("shading", f"unknown shading {shading!r}; valid: {', '.join(SHADINGS)}")
        V = len(self.mesh.vertices)
        linear = None
        if vertex_rgb is not None:
            vertex_rgb = np.asarray(vertex_rgb)
            if vertex_rgb.shape != (V, 3):
                raise InputError("vertex_rgb", f"must be ({V}, 3) colours, got {vertex_rgb.shape}")
            linear = _SRGB_TO_LINEAR[vertex_rgb.astype(np.uint8)]

        def appearance(hits: WallHits) -> tuple[np.ndarray, np.ndarray]:
            tri = self.mesh.faces[hits.face_ids]
            bary = _barycentric(hits.uv)
            normals = (hits.face_normals if self.mesh.vertex_normals is None
                       else interpolate(self.mesh.vertex_normals, tri, bary))
            albedo = self.albedo_rgb if linear is None else interpolate(linear, tri, bary)
            return albedo, normals

        img = self.renderer.render(T_ct_cam, intrinsics, appearance, shading=shading,
                                   two_sided=True)
        radiance = img.radiance
        if shading == "headlight":
            radiance = radiance * vignette(intrinsics, self.light.vignetting)[..., None]
        image = expose(radiance, auto_gain(radiance, self.light), self.light)
        return Rendering(image_rgb=image, depth_mm=img.depth_mm, normals=img.normals,
                         hit=img.hit, shading=img.shading)


def interpolate(vertex_values: np.ndarray, triangles: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-vertex values at hit points.

    Args:
        vertex_values: (V, C) values (colours, normals).
        triangles: (N, 3) vertex indices of the hit triangles.
        bary: (N, 3) weights of the triangles' corners (they sum to 1).

    Returns:
        (N, C) float32.
    """
    v = np.asarray(vertex_values, np.float32)
    return np.einsum("nk,nkc->nc", np.asarray(bary, np.float32), v[triangles])


def _barycentric(uv: np.ndarray) -> np.ndarray:
    """Open3D's ``primitive_uvs`` (u, v) → corner weights (1 − u − v, u, v): the hit point is
    ``(1 − u − v)·A + u·B + v·C`` of the triangle (A, B, C)."""
    u, v = uv[:, 0], uv[:, 1]
    return np.stack([1.0 - u - v, u, v], -1)

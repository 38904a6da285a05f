"""A virtual colonoscope: ray casting (Open3D RaycastingScene) against the painted wall.

The light sits at the scope tip, so irradiance falls with the inverse square of the distance
and with the angle of incidence (Lambert); a Blinn-Phong term (half vector = view direction,
as light and eye coincide) gives the highlights of wet mucosa. Then the light guide's angular
falloff, vignetting, an automatic gain like a scope's, sensor noise and gamma.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.io.intrinsics import Intrinsics
from colonmatch.phantom.geometry import WallMesh
from colonmatch.phantom.texture import Texture


@dataclasses.dataclass(frozen=True)
class LightSettings:
    intensity_mm2: float = 22.0 ** 2   # wall facing the tip at this distance has radiance = albedo
    specular: float = 0.35
    shininess: float = 40.0
    falloff_power: float = 1.5         # light guide: cos^p of the angle off the optical axis
    vignetting: float = 0.3
    read_noise: float = 0.006
    shot_noise: float = 0.012
    target_median: float = 0.2        # automatic gain aims the frame's median here (linear)
    gamma: float = 2.2


def ray_directions_cam(K: Intrinsics, rows: np.ndarray | None = None) -> np.ndarray:
    """(H', W, 3) ray directions in the camera frame with z = 1 (t_hit is then z-depth)."""
    import cv2

    rows = np.arange(K.height) if rows is None else np.asarray(rows)
    u, v = np.meshgrid(np.arange(K.width, dtype=np.float64), rows.astype(np.float64))
    pix = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
    if K.model == "fisheye":
        d = np.asarray(K.dist if K.dist else (0.0, 0.0, 0.0, 0.0), float)
        xy = cv2.fisheye.undistortPoints(pix, K.K, d).reshape(-1, 2)
    elif K.model == "opencv" and K.dist:
        xy = cv2.undistortPoints(pix, K.K, np.asarray(K.dist, float)).reshape(-1, 2)
    else:
        xy = np.stack([(pix[:, 0, 0] - K.cx) / K.fx, (pix[:, 0, 1] - K.cy) / K.fy], -1)
    out = np.concatenate([xy, np.ones((len(xy), 1))], -1)
    return out.reshape(len(rows), K.width, 3).astype(np.float32)


class Renderer:
    """Renders RGB and z-depth of the wall for camera poses ``T_world_cam`` (OpenCV axes)."""

    def __init__(self, mesh: WallMesh, texture: Texture, light: LightSettings = LightSettings()):
        import open3d as o3d

        self.mesh, self.texture, self.light = mesh, texture, light
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(mesh.vertices_mm.astype(np.float32)),
                                 o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
        self._rays: dict = {}
        self._corner_normals = mesh.vertex_normals[mesh.triangles].astype(np.float32)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> dict:
        import open3d as o3d

        rays = np.concatenate([origins, directions], -1).astype(np.float32)
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
        return {k: ans[k].numpy() for k in ("t_hit", "primitive_ids", "primitive_uvs")}

    def render(self, T_world_cam: np.ndarray, K: Intrinsics, *, rows: np.ndarray | None = None):
        """Linear radiance (H', W, 3) before gain and noise, z-depth (H', W) mm (NaN = miss)."""
        key = (K, None if rows is None else tuple(rows))
        if key not in self._rays:
            self._rays[key] = ray_directions_cam(K, rows)
        d_cam = self._rays[key]
        shape = d_cam.shape[:2]
        d_world = d_cam.reshape(-1, 3) @ T_world_cam[:3, :3].T.astype(np.float32)
        eye = T_world_cam[:3, 3].astype(np.float32)
        hit = self.cast(np.broadcast_to(eye, d_world.shape), d_world)
        t = hit["t_hit"]
        ok = np.isfinite(t)
        depth = np.where(ok, t, np.nan).astype(np.float32)
        rgb = np.zeros((len(t), 3), np.float32)
        if np.any(ok):
            fid = hit["primitive_ids"][ok].astype(np.int64)
            uv = hit["primitive_uvs"][ok]
            u, v = uv[:, :1], uv[:, 1:]
            w0 = 1.0 - u - v

            def interp(corners):  # barycentric interpolation of per-corner data (F, 3, C)
                c = corners[fid]
                return w0 * c[:, 0] + u * c[:, 1] + v * c[:, 2]

            st = interp(self.mesh.corner_st)
            albedo = self.texture.sample(st[:, 0], st[:, 1])
            n = interp(self._corner_normals)
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            t_ok = t[ok, None]
            to_eye = -d_world[ok] * t_ok                      # from the hit point to the tip
            dist2 = (to_eye * to_eye).sum(1)
            cos_i = np.clip((n * to_eye).sum(1) / np.sqrt(dist2), 0.0, 1.0)
            Lt = self.light
            # Off-axis falloff of the light guide, per pixel (z = 1 rays: |d| = 1 / cos).
            cos_axis2 = 1.0 / (d_cam.reshape(-1, 3)[ok] ** 2).sum(1)
            E = Lt.intensity_mm2 / dist2 * cos_axis2 ** (Lt.falloff_power / 2)
            spec = Lt.specular * np.exp(Lt.shininess * np.log(np.maximum(cos_i, 1e-6)))
            rgb[ok] = (albedo * cos_i[:, None] + spec[:, None]) * E[:, None]
        h, w_ = shape
        rgb = rgb.reshape(h, w_, 3)
        return rgb, depth.reshape(shape)

    def vignette(self, K: Intrinsics, rows: np.ndarray | None = None) -> np.ndarray:
        v = np.arange(K.height) if rows is None else np.asarray(rows)
        uu, vv = np.meshgrid(np.arange(K.width), v)
        r2 = ((uu - K.cx) / (K.width / 2)) ** 2 + ((vv - K.cy) / (K.width / 2)) ** 2
        return (1.0 - self.light.vignetting * r2).clip(0.2, 1.0).astype(np.float32)


def expose(radiance: np.ndarray, gain: float, light: LightSettings, rng: np.random.Generator) -> np.ndarray:
    """Gain, sensor noise, a soft knee and gamma: linear radiance → uint8 RGB."""
    x = radiance * gain
    sigma = np.sqrt(light.read_noise**2 + light.shot_noise**2 * np.clip(x, 0, None))
    x = x + sigma * rng.standard_normal(x.shape, dtype=np.float32)
    # A soft knee, as scope processors have, keeps texture on the near wall; highlights still clip.
    x = 1.0 - np.exp(-1.6 * np.clip(x, 0.0, None))
    x = x ** (1.0 / light.gamma)
    return np.round(x * 255.0).astype(np.uint8)

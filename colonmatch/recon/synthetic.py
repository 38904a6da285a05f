"""Exact synthetic views of a textured plane, for tests and the benchmark.

A plane textured with a smooth random image is imaged by pinhole cameras through the
plane-to-image homography (one ``cv2.warpPerspective`` each), so the true depth of every
pixel is known analytically.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from colonmatch.transforms import look_at


@dataclasses.dataclass(frozen=True)
class PlaneScene:
    """A textured plane in the world.

    Attributes:
        point: (3,) a point on the plane (world, mm); the texture's centre.
        normal: (3,) unit normal.
        texture: (Ht, Wt) float32 gray levels.
        texel_mm: size of one texture pixel on the plane.
    """

    point: np.ndarray
    normal: np.ndarray
    texture: np.ndarray
    texel_mm: float

    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.normal / np.linalg.norm(self.normal)
        a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(n, a)
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(n, e1)

    def render(self, K: np.ndarray, T_world_cam: np.ndarray, size: tuple[int, int], *,
               gain: float = 1.0, vignette: float = 0.0) -> np.ndarray:
        """(H, W) uint8 image; ``gain`` and ``vignette`` mimic a light that moves with the scope."""
        w, h = size
        e1, e2 = self._axes()
        ht, wt = self.texture.shape
        s = self.texel_mm
        origin = self.point - s * ((wt - 1) / 2 * e1 + (ht - 1) / 2 * e2)
        T_cam_world = np.linalg.inv(T_world_cam)
        R, t = T_cam_world[:3, :3], T_cam_world[:3, 3]
        H = K @ np.column_stack([R @ (s * e1), R @ (s * e2), R @ origin + t])
        img = cv2.warpPerspective(self.texture, H, (w, h), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REFLECT)
        if vignette:
            v, u = np.mgrid[0:h, 0:w]
            r2 = ((u - K[0, 2]) / w) ** 2 + ((v - K[1, 2]) / h) ** 2
            img = img * (1.0 - vignette * r2 / 0.5)
        return np.clip(img * gain, 0, 255).astype(np.uint8)

    def depth(self, K: np.ndarray, T_world_cam: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """(H, W) float32 true z-depth (NaN where the plane is behind the camera)."""
        w, h = size
        T_cam_world = np.linalg.inv(T_world_cam)
        n_c = T_cam_world[:3, :3] @ self.normal
        d_c = n_c @ (T_cam_world[:3, :3] @ self.point + T_cam_world[:3, 3])
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        rays = np.linalg.solve(K, np.stack([u.ravel(), v.ravel(), np.ones(u.size)]))
        with np.errstate(divide="ignore"):
            z = d_c / (n_c @ rays)
        z[z <= 0] = np.nan
        return z.reshape(h, w).astype(np.float32)


def random_texture(shape: tuple[int, int], *, seed: int, blur_px: float = 1.5) -> np.ndarray:
    """Smooth random gray texture (float32, mean ≈ 128) with detail at several scales."""
    rng = np.random.default_rng(seed)
    h, w = shape
    out = np.zeros((h, w), np.float32)
    for scale, amp in ((1, 1.0), (4, 0.8), (16, 0.6)):
        noise = rng.standard_normal((max(h // scale, 2), max(w // scale, 2))).astype(np.float32)
        out += amp * cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
    out = cv2.GaussianBlur(out, (0, 0), blur_px)
    out = (out - out.mean()) / (out.std() + 1e-6)
    return np.clip(128.0 + 40.0 * out, 5, 230).astype(np.float32)


def plane_scene(*, seed: int, distance_mm: float = 30.0, tilt_deg: float = 20.0,
                texture_px: int = 1024, extent_mm: float = 120.0) -> PlaneScene:
    """A tilted textured plane ``distance_mm`` in front of the world origin along +z."""
    a = np.radians(tilt_deg)
    normal = np.array([0.0, np.sin(a), -np.cos(a)])
    return PlaneScene(point=np.array([0.0, 0.0, distance_mm]), normal=normal,
                      texture=random_texture((texture_px, texture_px), seed=seed),
                      texel_mm=extent_mm / texture_px)


def sideways_poses(n: int, step_mm: float, *, look_dist_mm: float = 30.0) -> np.ndarray:
    """(n, 4, 4) T_world_cam of cameras on the x axis, centred on 0, looking along +z."""
    xs = (np.arange(n) - (n - 1) / 2) * step_mm
    return np.stack([look_at(np.array([x, 0, 0]), np.array([x, 0, look_dist_mm]),
                             np.array([0.0, -1.0, 0.0])) for x in xs])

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
        return _expose(img, K, gain, vignette)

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


_SCENES: dict = {}


@dataclasses.dataclass(frozen=True)
class MeshScene:
    """A triangle mesh with a procedural 3D texture (sum of random sinusoids), ray-cast."""

    vertices: np.ndarray
    triangles: np.ndarray
    freqs: np.ndarray
    phases: np.ndarray
    amps: np.ndarray

    def _cast(self, K: np.ndarray, T_world_cam: np.ndarray, size: tuple[int, int],
              ss: int = 1) -> tuple[np.ndarray, np.ndarray]:
        import open3d as o3d

        scene = _SCENES.get(id(self))
        if scene is None:
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                                o3d.core.Tensor(self.triangles.astype(np.uint32)))
            _SCENES.clear()
            _SCENES[id(self)] = scene
        w, h = size
        v, u = np.mgrid[0:h * ss, 0:w * ss].astype(np.float64)
        u, v = (u + 0.5) / ss - 0.5, (v + 0.5) / ss - 0.5
        d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
        d_w = d_cam @ T_world_cam[:3, :3].T
        o_w = np.broadcast_to(T_world_cam[:3, 3], d_w.shape)
        rays = np.concatenate([o_w, d_w], -1).reshape(-1, 6).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(h * ss, w * ss)
        t[~np.isfinite(t)] = np.nan
        return t, o_w + d_w * t[..., None]  # t is z-depth since d_cam has z = 1

    def render(self, K: np.ndarray, T_world_cam: np.ndarray, size: tuple[int, int], *,
               gain: float = 1.0, vignette: float = 0.0, ss: int = 2) -> np.ndarray:
        """(H, W) uint8 image, ``ss``×``ss`` supersampled."""
        w, h = size
        _, X = self._cast(K, T_world_cam, size, ss)
        tex = 128.0 + np.sin(np.nan_to_num(X) @ self.freqs.T + self.phases) @ self.amps
        tex = np.where(np.isnan(X[..., 0]), 0.0, tex)
        img = tex.reshape(h, ss, w, ss).mean(axis=(1, 3))
        return _expose(img, K, gain, vignette)

    def depth(self, K: np.ndarray, T_world_cam: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """(H, W) float32 true z-depth at pixel centres (NaN = no hit)."""
        return self._cast(K, T_world_cam, size, 1)[0].astype(np.float32)


def bumpy_scene(*, seed: int, distance_mm: float = 30.0, bump_mm: float = 4.0,
                extent_mm: float = 120.0, n: int = 241, wavelength_mm: float = 2.5) -> MeshScene:
    """A bumpy wall (height field facing −z) ``distance_mm`` ahead of the origin."""
    rng = np.random.default_rng(seed)
    xs = np.linspace(-extent_mm / 2, extent_mm / 2, n)
    X, Y = np.meshgrid(xs, xs)
    Z = distance_mm + bump_mm * (np.sin(X / 9.0 + 1.0) * np.cos(Y / 7.0)
                                 + 0.5 * np.sin((X + Y) / 5.0))
    verts = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    tris = np.concatenate([np.column_stack([a, a + 1, a + n]),
                           np.column_stack([a + 1, a + n + 1, a + n])])
    m = 40
    dirs = rng.standard_normal((m, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    wl = wavelength_mm * np.exp(rng.uniform(0, np.log(8.0), m))
    freqs = dirs * (2 * np.pi / wl)[:, None]
    amps = 60.0 / np.sqrt(m) * (wl / wl.max()) ** 0.3 * rng.uniform(0.5, 1.0, m)
    return MeshScene(vertices=verts, triangles=tris, freqs=freqs,
                     phases=rng.uniform(0, 2 * np.pi, m), amps=amps)


def _expose(img: np.ndarray, K: np.ndarray, gain: float, vignette: float) -> np.ndarray:
    """A light moving with the scope: radial vignetting about the principal point, then gain."""
    if vignette:
        h, w = img.shape[:2]
        v, u = np.mgrid[0:h, 0:w]
        r2 = ((u - K[0, 2]) / w) ** 2 + ((v - K[1, 2]) / h) ** 2
        img = img * (1.0 - vignette * r2 / 0.5)
    return np.clip(img * gain, 0, 255).astype(np.uint8)

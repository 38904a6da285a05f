"""A virtual colonoscope: ray casting against a colon wall, under the scope's own light.

One light model for every scope image the project makes: the phantom's video (the input of
every test and of the demo) and the viewer's virtual endoscopy from a registered camera, so
that a rendering looks like the frame it is compared with.

The light sits at the scope tip, so irradiance falls with the inverse square of the distance
and with the angle of incidence (Lambert); a Blinn-Phong term (half vector = view direction,
as light and eye coincide) gives the highlights of wet mucosa. Then the light guide's angular
falloff, vignetting, an automatic gain like a scope's, sensor noise, a soft knee and gamma.

:class:`ScopeRenderer` ray casts a :class:`colonmatch.ctc.mesh.ColonMesh` from camera poses
``T_world_cam`` (OpenCV axes: x right, y down, z forward) and shades the hits; the wall's
look at each hit (albedo and normal) comes from the caller's ``appearance`` function (the
phantom's painted texture, the viewer's plain mucosa or σ colours). :func:`vignette`,
:func:`auto_gain` and :func:`expose` turn the linear radiance into a uint8 frame. Lengths in
the mesh's unit (mm).
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from typing import Literal

import numpy as np

from colonmatch.ctc.mesh import ColonMesh
from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics

__all__ = ["SHADINGS", "Appearance", "LightSettings", "ScopeImage", "ScopeRenderer", "WallHits",
           "auto_gain", "expose", "ray_directions_cam", "vignette"]

Shading = Literal["headlight", "flat"]
SHADINGS = ("headlight", "flat")


@dataclasses.dataclass(frozen=True)
class LightSettings:
    """The scope's light and camera response.

    Attributes:
        intensity_mm2: a wall facing the tip at sqrt(this) mm has radiance = albedo.
        specular, shininess: Blinn-Phong highlight strength and exponent (0: no highlights).
        falloff_power: the light guide's falloff, cos^p of the angle off the optical axis.
        vignetting: 1 − vignetting·r², r = 1 at the frame's left and right edges.
        read_noise, shot_noise: sensor noise (linear units) when :func:`expose` adds noise.
        target_median: the automatic gain aims the frame's median green here (linear).
        knee: strength of the soft knee 1 − exp(−knee·x) that scope processors apply.
        gamma: display gamma.
    """

    intensity_mm2: float = 22.0 ** 2
    specular: float = 0.35
    shininess: float = 40.0
    falloff_power: float = 1.5
    vignetting: float = 0.3
    read_noise: float = 0.006
    shot_noise: float = 0.012
    target_median: float = 0.2
    knee: float = 1.6
    gamma: float = 2.2

    def __post_init__(self) -> None:
        for name in ("intensity_mm2", "target_median", "knee", "gamma"):
            if not 0.0 < getattr(self, name) < float("inf"):
                raise InputError(name, f"must be > 0, got {getattr(self, name)!r}")
        for name in ("specular", "shininess", "falloff_power", "read_noise", "shot_noise"):
            if not 0.0 <= getattr(self, name) < float("inf"):
                raise InputError(name, f"must be >= 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.vignetting <= 1.0:
            raise InputError("vignetting", f"must be in [0, 1], got {self.vignetting!r}")


@dataclasses.dataclass(frozen=True)
class WallHits:
    """The rays of one rendering that hit the wall: what an ``appearance`` looks up.

    Attributes:
        face_ids: (n,) int64 hit triangle of each ray.
        uv: (n, 2) float32 Open3D's ``primitive_uvs``: the hit is ``(1 − u − v)·A + u·B +
            v·C`` of the triangle (A, B, C).
        face_normals: (n, 3) float32 the hit triangles' own unit normals.
    """

    face_ids: np.ndarray
    uv: np.ndarray
    face_normals: np.ndarray


# The wall's look at the hits: (albedo (n, 3) linear RGB, or (3,) for all; normals (n, 3) in
# the mesh's frame, any length).
Appearance = Callable[[WallHits], tuple[np.ndarray, np.ndarray]]


@dataclasses.dataclass(frozen=True)
class ScopeImage:
    """One rendering at the rendered rows (all of them, or a field's).

    Attributes:
        radiance: (H', W, 3) float32 linear radiance before vignetting, gain and noise (0 off
            the wall).
        depth_mm: (H', W) float32 z-depth along the camera's axis, NaN where no wall is hit.
        normals: (H', W, 3) float32 unit wall normals (the mesh's frame), NaN off the wall.
        hit: (H', W) bool, where a ray hit the wall.
        shading: (H', W) float32 irradiance × cos(incidence) (``flat``: cos(incidence)), 0 off
            the wall: the geometry's share of the brightness, without colours.
    """

    radiance: np.ndarray
    depth_mm: np.ndarray
    normals: np.ndarray
    hit: np.ndarray
    shading: np.ndarray


def ray_directions_cam(K: Intrinsics, rows: np.ndarray | None = None) -> np.ndarray:
    """(H', W, 3) float32 camera-frame ray through each pixel centre, scaled to z = 1 (so a
    ray's hit parameter is the pixel's z-depth). Distortion is undone as OpenCV's
    ``undistortPoints`` does (``fisheye``: always, its equidistant projection is not a
    pinhole even without coefficients; ``opencv``: when it has coefficients).

    Args:
        K: the camera.
        rows: the image rows to cast (a field's), None = all.
    """
    import cv2

    rows = np.arange(K.height) if rows is None else np.asarray(rows)
    u, v = np.meshgrid(np.arange(K.width, dtype=np.float64), rows.astype(np.float64))
    pix = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
    if K.model == "fisheye":
        d = np.asarray(K.dist if K.dist else (0.0, 0.0, 0.0, 0.0), float)
        xy = cv2.fisheye.undistortPoints(pix, K.K, d).reshape(-1, 2)
    elif K.model == "opencv" and any(K.dist):
        xy = cv2.undistortPoints(pix, K.K, np.asarray(K.dist, float)).reshape(-1, 2)
    else:
        xy = np.stack([(pix[:, 0, 0] - K.cx) / K.fx, (pix[:, 0, 1] - K.cy) / K.fy], -1)
    out = np.concatenate([xy, np.ones((len(xy), 1))], -1)
    return out.reshape(len(rows), K.width, 3).astype(np.float32)


def vignette(K: Intrinsics, strength: float, rows: np.ndarray | None = None) -> np.ndarray:
    """(H', W) float32 vignetting 1 − strength·r², clipped to [0.2, 1].

    r is the distance from the principal point in half image widths, in square-pixel units
    (rows count fx / fy each), so r = 1 at the left and right edges, and a field or a resize
    of the frame (with its intrinsics) sees the same vignetting as the full frame.
    """
    v = np.arange(K.height) if rows is None else np.asarray(rows)
    uu, vv = np.meshgrid(np.arange(K.width), v)
    r2 = ((uu - K.cx) / (K.width / 2)) ** 2 + ((vv - K.cy) * (K.fx / K.fy) / (K.width / 2)) ** 2
    return (1.0 - strength * r2).clip(0.2, 1.0).astype(np.float32)


def auto_gain(radiance: np.ndarray, light: LightSettings) -> float:
    """The scope's automatic gain for one frame: ``target_median`` over the median green of
    the lit pixels (the phantom smooths it over time, as a scope's does)."""
    green = radiance[..., 1]
    med = float(np.median(green[green > 0])) if np.any(green > 0) else 1.0
    return light.target_median / max(med, 1e-6)


def expose(radiance: np.ndarray, gain: float, light: LightSettings,
           rng: np.random.Generator | None = None) -> np.ndarray:
    """Gain, sensor noise (with ``rng``; none without), a soft knee and gamma: linear
    radiance (..., 3) → uint8 RGB."""
    x = radiance * gain
    if rng is not None:
        sigma = np.sqrt(light.read_noise**2 + light.shot_noise**2 * np.clip(x, 0, None))
        x = x + sigma * rng.standard_normal(x.shape, dtype=np.float32)
    # A soft knee, as scope processors have, keeps texture on the near wall; highlights still clip.
    x = 1.0 - np.exp(-light.knee * np.clip(x, 0.0, None))
    x = x ** (1.0 / light.gamma)
    return np.round(x * 255.0).astype(np.uint8)


class ScopeRenderer:
    """Renders a colon wall from camera poses under the scope's light.

    Rays per (intrinsics, rows) are cached; ``render`` may be called from several threads
    (Open3D's cast releases the GIL and holds no per-call state).

    Args:
        mesh: the wall.
        light: the scope's light.
    """

    def __init__(self, mesh: ColonMesh, light: LightSettings = LightSettings()):
        self.mesh, self.light = mesh, light
        self._rays: dict = {}
        self._lock = threading.Lock()

    def rays(self, K: Intrinsics, rows: np.ndarray | None = None) -> np.ndarray:
        """(H', W, 3) :func:`ray_directions_cam` of ``K`` at ``rows`` (cached)."""
        key = (K, None if rows is None else tuple(rows))
        with self._lock:
            if key not in self._rays:
                self._rays[key] = ray_directions_cam(K, rows)
            return self._rays[key]

    def render(self, T_world_cam: np.ndarray, K: Intrinsics, appearance: Appearance, *,
               rows: np.ndarray | None = None, shading: Shading = "headlight",
               two_sided: bool = False) -> ScopeImage:
        """The wall as the camera ``T_world_cam`` (4, 4) sees it.

        Args:
            T_world_cam: camera → world (the mesh's frame), rigid.
            K: the camera's intrinsics.
            appearance: albedo and normals at the hits.
            rows: the image rows to render (one field of an interlaced frame), None = all.
            shading: ``headlight``: the scope's light (falloff with distance and off the axis,
                highlights); ``flat``: cos(incidence) × albedo only, so far wall stays readable.
            two_sided: light the wall seen from behind too (a camera a wrong registration puts
                outside the colon sees the wall instead of a black frame); else it is black.
        """
        if shading not in SHADINGS:
            raise InputError("shading", f"unknown shading {shading!r}; valid: "
                             f"{', '.join(SHADINGS)}")
        T_world_cam = np.asarray(T_world_cam)
        d_cam = self.rays(K, rows)
        shape = d_cam.shape[:2]
        d_world = d_cam.reshape(-1, 3) @ T_world_cam[:3, :3].T.astype(np.float32)
        eye = T_world_cam[:3, 3].astype(np.float32)
        ans = self.mesh.cast_rays(eye, d_world)
        t = ans["t_hit"]
        ok = np.isfinite(t)
        depth = np.where(ok, t, np.nan).astype(np.float32)
        rgb = np.zeros((len(t), 3), np.float32)
        normals = np.full((len(t), 3), np.nan, np.float32)
        shade = np.zeros(len(t), np.float32)
        if np.any(ok):
            hits = WallHits(face_ids=ans["primitive_ids"][ok].astype(np.int64),
                            uv=ans["primitive_uvs"][ok], face_normals=ans["primitive_normals"][ok])
            albedo, n = appearance(hits)
            n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            t_ok = t[ok, None]
            to_eye = -d_world[ok] * t_ok                      # from the hit point to the tip
            dist2 = (to_eye * to_eye).sum(1)
            cos_i = (n * to_eye).sum(1) / np.sqrt(dist2)
            cos_i = np.clip(np.abs(cos_i) if two_sided else cos_i, 0.0, 1.0)
            if shading == "headlight":
                Lt = self.light
                # Off-axis falloff of the light guide, per pixel (z = 1 rays: |d| = 1 / cos).
                cos_axis2 = 1.0 / (d_cam.reshape(-1, 3)[ok] ** 2).sum(1)
                E = Lt.intensity_mm2 / dist2 * cos_axis2 ** (Lt.falloff_power / 2)
                spec = Lt.specular * np.exp(Lt.shininess * np.log(np.maximum(cos_i, 1e-6)))
                rgb[ok] = (albedo * cos_i[:, None] + spec[:, None]) * E[:, None]
                shade[ok] = cos_i * E
            else:
                rgb[ok] = albedo * cos_i[:, None]
                shade[ok] = cos_i
            normals[ok] = n
        h, w = shape
        return ScopeImage(radiance=rgb.reshape(h, w, 3), depth_mm=depth.reshape(shape),
                          normals=normals.reshape(h, w, 3), hit=ok.reshape(shape),
                          shading=shade.reshape(shape))

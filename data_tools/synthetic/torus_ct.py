"""Small synthetic CT volumes with an analytic wall, for the CTC stage's tests.

A torus of air (the colon) in soft tissue, inside a body cylinder with air outside it, with a
spherical polyp on the outer wall, an optional fold ridge, and an air bubble elsewhere in the
body (stray gas). The CT is air + (wall - air) * Phi(d / blur), d the signed distance to the
lumen, so the half-way level sits exactly on the analytic wall.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.special import ndtr

from colonmatch.io.ct import CTVolume

AIR_HU, WALL_HU = -1000.0, 40.0


@dataclasses.dataclass(frozen=True)
class Torus:
    """Analytic colon: a torus of radii (R, r) about the world z axis through ``centre_mm``."""

    centre_mm: np.ndarray
    R_mm: float = 24.0
    r_mm: float = 8.0
    polyp_angle_rad: float = 0.6      # where along the ring the polyp sits
    polyp_radius_mm: float = 3.5      # sphere radius; it protrudes polyp_height_mm into the lumen
    polyp_height_mm: float = 2.5
    fold_angle_rad: float | None = None  # a ridge across the tube at this ring angle
    fold_height_mm: float = 3.0
    fold_sigma_mm: float = 1.2

    @property
    def polyp_base_mm(self) -> np.ndarray:
        """Base centre of the polyp on the wall (outer equator of the ring)."""
        c, s = np.cos(self.polyp_angle_rad), np.sin(self.polyp_angle_rad)
        return self.centre_mm + (self.R_mm + self.r_mm) * np.array([c, s, 0.0])

    @property
    def polyp_apex_mm(self) -> np.ndarray:
        c, s = np.cos(self.polyp_angle_rad), np.sin(self.polyp_angle_rad)
        return self.centre_mm + (self.R_mm + self.r_mm - self.polyp_height_mm) * np.array([c, s, 0.0])

    @property
    def polyp_sphere_centre_mm(self) -> np.ndarray:
        c, s = np.cos(self.polyp_angle_rad), np.sin(self.polyp_angle_rad)
        off = self.R_mm + self.r_mm - self.polyp_height_mm + self.polyp_radius_mm
        return self.centre_mm + off * np.array([c, s, 0.0])

    def signed_distance(self, p_mm: np.ndarray) -> np.ndarray:
        """(N,) approximate signed distance to the lumen: < 0 in air, > 0 in tissue."""
        q = p_mm - self.centre_mm
        rho = np.hypot(q[:, 0], q[:, 1])
        r = np.full(len(q), self.r_mm)
        if self.fold_angle_rad is not None:
            phi = np.arctan2(q[:, 1], q[:, 0])
            dphi = (phi - self.fold_angle_rad + np.pi) % (2 * np.pi) - np.pi
            r = r - self.fold_height_mm * np.exp(-0.5 * (dphi * self.R_mm / self.fold_sigma_mm) ** 2)
        d_tube = np.hypot(rho - self.R_mm, q[:, 2]) - r
        d_polyp = self.polyp_radius_mm - np.linalg.norm(p_mm - self.polyp_sphere_centre_mm, axis=1)
        return np.maximum(d_tube, d_polyp)


def rotation(axis, angle_rad: float) -> np.ndarray:
    """(3, 3) rotation by ``angle_rad`` about ``axis`` (Rodrigues)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * K @ K


def make_volume(torus: Torus, *, spacing_xyz=(0.7, 0.8, 1.0), direction=np.eye(3), blur_mm: float = 0.7,
                noise_hu: float = 15.0, seed: int = 0, body_radius_mm: float = 38.0, bubble_radius_mm: float = 5.0,
                margin_mm: float = 3.0) -> CTVolume:
    """A CTVolume around ``torus`` whose grid axes are ``direction``'s columns.

    The body is a cylinder about the image's slice axis (``direction[:, 2]``), as in a real
    scan, with air outside it; the torus's own axis (world z) may be oblique to it.
    """
    spacing = np.asarray(spacing_xyz, float)
    direction = np.asarray(direction, float)
    axis = direction[:, 2]
    cos_t = abs(axis[2])
    half_z = (torus.R_mm + torus.r_mm) * np.sqrt(max(1 - cos_t ** 2, 0.0)) + torus.r_mm * cos_t + margin_mm
    half = np.array([body_radius_mm + margin_mm, body_radius_mm + margin_mm, half_z])
    shape_xyz = np.ceil(2 * half / spacing).astype(int) + 1
    origin = torus.centre_mm - direction @ (spacing * (shape_xyz - 1) / 2)
    k, j, i = np.meshgrid(*(np.arange(n, dtype=np.float32) for n in shape_xyz[::-1]), indexing="ij")
    ijk = np.stack([i.ravel(), j.ravel(), k.ravel()], -1)
    p = origin + (ijk * spacing) @ direction.T
    d = torus.signed_distance(p)
    q = (p - torus.centre_mm) @ direction          # image-axis coordinates about the centre
    d = np.minimum(d, body_radius_mm - np.hypot(q[:, 0], q[:, 1]))   # outside air
    if bubble_radius_mm > 0:   # stray gas in the body, in the hole of the ring
        d = np.minimum(d, np.linalg.norm(q, axis=1) - bubble_radius_mm)
    rng = np.random.default_rng(seed)
    hu = AIR_HU + (WALL_HU - AIR_HU) * ndtr(d / blur_mm) + rng.normal(0.0, noise_hu, len(d))
    hu_zyx = hu.reshape(tuple(shape_xyz[::-1])).astype(np.float32)
    return CTVolume(hu_zyx=hu_zyx, spacing_xyz=spacing, origin_xyz=origin, direction=direction)


def ring_centerline(torus: Torus, step_mm: float = 1.0) -> np.ndarray:
    """(K, 3) the torus's centre circle from angle 0, in ``step_mm`` steps (not closed)."""
    phi = np.arange(0.0, 2 * np.pi * torus.R_mm, step_mm) / torus.R_mm
    return torus.centre_mm + torus.R_mm * np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], -1)


def true_distance_mm(torus: Torus, points_mm: np.ndarray) -> np.ndarray:
    """Unsigned distance of points to the analytic wall (the signed distance's magnitude)."""
    return np.abs(torus.signed_distance(points_mm))


def area_samples(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points uniform over a mesh's area: accuracy is judged per mm^2, not per vertex."""
    rng = np.random.default_rng(seed)
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(faces), n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    w = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], -1)
    return np.einsum("nk,nkd->nd", w, tri[f])

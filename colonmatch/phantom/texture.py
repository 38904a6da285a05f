"""Painted mucosa: a procedural texture defined on the wall's (s, θ) surface coordinates.

Like the paper's painted phantom it is fixed to the surface, so every view sees the same paint:
a pink base, a branching vessel network and fine noise at several scales.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter

BASE_RGB = np.array([0.86, 0.50, 0.46], np.float32)
VESSEL_RGB = np.array([0.55, 0.16, 0.16], np.float32)


@dataclasses.dataclass(frozen=True)
class Texture:
    """Albedo image: rows along s (``mm_per_row``), columns over θ ∈ [0, 2π) (periodic)."""

    rgb: np.ndarray          # (H, W, 3) float32 in [0, 1]
    mm_per_row: float

    def sample(self, s_mm: np.ndarray, theta_rad: np.ndarray) -> np.ndarray:
        """Bilinear albedo at (s, θ); (N,) each → (N, 3)."""
        h, w = self.rgb.shape[:2]
        n = np.size(s_mm)
        width = 1024                      # cv2.remap maps must stay below 32767 columns
        pad = (-n) % width
        row = np.pad(np.asarray(s_mm, np.float32).ravel() / self.mm_per_row, (0, pad))
        col = np.pad(np.asarray(theta_rad, np.float32).ravel() * (w / (2 * np.pi)), (0, pad))
        col = np.mod(col, w).astype(np.float32)
        out = cv2.remap(self.rgb, col.reshape(-1, width), row.reshape(-1, width).astype(np.float32),
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        return out.reshape(-1, 3)[:n]


def make_texture(length_mm: float, mean_radius_mm: float, seed: int, *, mm_per_px: float = 0.1) -> Texture:
    rng = np.random.default_rng([seed, 23])
    H = int(np.ceil(length_mm / mm_per_px)) + 2
    W = int(np.ceil(2 * np.pi * mean_radius_mm / mm_per_px / 64) * 64)
    px_per_mm_col = W / (2 * np.pi * mean_radius_mm)
    # Brightness and redness noise at 0.3, 1.5 and 6 mm (wrapped around θ).
    def field(sigma_mm):
        f = gaussian_filter(rng.normal(size=(H, W)).astype(np.float32),
                            (sigma_mm / mm_per_px, sigma_mm * px_per_mm_col), mode=("nearest", "wrap"))
        return f / (f.std() + 1e-9)
    shade = 1.0 + 0.05 * field(0.3) + 0.07 * field(1.5) + 0.08 * field(6.0)
    redness = 0.06 * field(3.0)
    vessels = _vessels(H, W, mm_per_px, px_per_mm_col, length_mm, mean_radius_mm, rng)
    rgb = BASE_RGB[None, None] * shade[..., None]
    rgb[..., 1:] -= redness[..., None]
    rgb = rgb * (1 - vessels[..., None]) + VESSEL_RGB[None, None] * shade[..., None] * vessels[..., None]
    return Texture(rgb=np.clip(rgb, 0.0, 1.0).astype(np.float32), mm_per_row=mm_per_px)


def _vessels(H, W, mm_per_px, px_col, length_mm, radius_mm, rng) -> np.ndarray:
    """A branching vessel network: random-walk trees, drawn anti-aliased, width tapering."""
    canvas = np.zeros((H, 3 * W), np.float32)     # three copies across the seam, folded after
    area = length_mm * 2 * np.pi * radius_mm
    n_trees = int(area / 260.0)
    scale = 8  # sub-pixel precision for cv2 drawing

    def to_px(p):
        return (int(round((p[1] * px_col + W) * scale)), int(round(p[0] / mm_per_px * scale)))

    for _ in range(n_trees):
        stack = [(np.array([rng.uniform(0, length_mm), rng.uniform(0, 2 * np.pi * radius_mm)]),
                  rng.uniform(0, 2 * np.pi), rng.uniform(0.25, 0.45), 0)]
        while stack:
            p, ang, width, depth = stack.pop()
            n_steps = int(rng.integers(6, 18))
            strength = rng.uniform(0.45, 0.85)
            for _ in range(n_steps):
                ang += rng.normal(0, 0.35)
                q = p + rng.uniform(0.6, 1.4) * np.array([np.cos(ang), np.sin(ang)])
                thick = max(1, int(round(width / mm_per_px)))
                cv2.line(canvas, to_px(p), to_px(q), strength, thick, cv2.LINE_AA, shift=3)
                p = q
                if depth < 4 and rng.random() < 0.12:
                    stack.append((p.copy(), ang + rng.choice([-1, 1]) * rng.uniform(0.4, 1.0),
                                  width * 0.7, depth + 1))
            width *= 0.8
    v = canvas[:, :W] + canvas[:, W:2 * W] + canvas[:, 2 * W:]
    v = gaussian_filter(v, 0.6)
    return np.clip(v, 0.0, 0.9)

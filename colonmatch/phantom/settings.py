"""Phantom settings: one frozen dataclass, two presets (the paper's phantom and random colons)."""

from __future__ import annotations

import dataclasses
from typing import Literal

Preset = Literal["paper", "random"]
PRESETS = ("paper", "random")


@dataclasses.dataclass(frozen=True)
class PhantomSettings:
    """Everything that shapes a phantom. Lengths in mm, angles in degrees, times in s."""

    preset: Preset = "paper"
    seed: int = 0
    # Geometry.
    length_mm: float = 250.0           # centreline arc length (paper: 25 cm transverse colon)
    radius_mm: tuple[float, float] = (20.0, 30.0)   # lumen radius range along the segment
    fold_spacing_mm: tuple[float, float] = (20.0, 35.0)
    fold_height_mm: tuple[float, float] = (3.0, 8.0)
    polyp_diameters_mm: tuple[float, ...] = (8.0, 15.0)
    target_polyp: int = 1              # index into polyp_diameters_mm the sweep looks at
    sweep_target: Literal["polyp", "fold"] = "polyp"   # "fold": the negative case, no polyp in view
    ds_mm: float = 0.5                 # mesh step along the centreline
    # CT.
    spacing_mm: tuple[float, float, float] = (0.7, 0.7, 1.0)
    origin_mm: tuple[float, float, float] = (-160.0, -140.0, -220.0)
    noise_hu: float = 20.0
    blur_mm: float = 0.7               # CT point-spread function (Gaussian sigma)
    # Video.
    width: int = 1920
    height: int = 540
    interlaced: bool = True
    fps: float = 25.0
    n_frames: int = 48
    hfov_deg: float = 120.0
    camera_model: Literal["pinhole", "fisheye"] = "pinhole"
    distance_mm: tuple[float, float] = (15.0, 35.0)  # tip-to-polyp distance over the sweep
    write_dicom: bool = False


def preset_settings(preset: str, seed: int = 0, **overrides) -> PhantomSettings:
    """Settings of a named preset; ``random`` draws the shape parameters from ``seed``."""
    import numpy as np

    from colonmatch.errors import InputError

    if preset not in PRESETS:
        raise InputError("--preset", f"unknown preset {preset!r}; valid: {', '.join(PRESETS)}")
    if preset == "paper":
        s = PhantomSettings(preset="paper", seed=seed)
    else:
        rng = np.random.default_rng([seed, 1])
        n_polyps = int(rng.integers(1, 5))
        diam = tuple(float(round(d, 1)) for d in rng.uniform(5.0, 20.0, n_polyps))
        s = PhantomSettings(
            preset="random",
            seed=seed,
            length_mm=float(round(rng.uniform(150.0, 350.0), 1)),
            polyp_diameters_mm=diam,
            target_polyp=int(rng.integers(0, n_polyps)),
            camera_model="fisheye" if rng.random() < 0.3 else "pinhole",
            hfov_deg=float(round(rng.uniform(100.0, 140.0), 1)),
        )
    return dataclasses.replace(s, **overrides)

"""Settings of the CTC stage: one frozen dataclass, saved with every result (ctc.json)."""

from __future__ import annotations

import dataclasses
import math

from colonmatch.errors import InputError
from colonmatch.settings import is_whole


@dataclasses.dataclass(frozen=True)
class CTCSettings:
    """Everything that shapes the CTC surface and its patches. HU, mm, counts.

    Attributes:
        air_threshold_hu: voxels below it are air when segmenting (published CTC pipelines
            use about -800 HU).
        surface_level_hu: marching-cubes level, the half-way level between air (-1000) and
            the wall (about 0): the partial-volume edge sits there.
        n_patches: patches over the wall, polyp patches included (paper: 370).
        patch_radius_mm: geodesic radius of a patch: the wall an OC sweep around a polyp sees.
            Measured on the paper phantom (``benchmarks/bench_ctc.py --phantom new``): the
            sweep's depth maps cover 8200 mm^2 of wall around the 15 mm polyp (equivalent disc
            radius 51 mm); the geodesic disc about the polyp that best overlaps it has a radius
            of 50 mm (IoU 0.53), and out to 45 mm at least 84 % of the disc is seen. But the
            reconstruction is accurate near the fixated polyp and worse far from it, and on the
            paper phantom (ground-truth poses, fixed scale) CPD separates the two polyps better
            with 17 mm patches (σ ratio 1.75, correct polyp first) than with 50 mm patches
            (1.24). 17 mm is what the run crops the OC view to (0.6 × the 28 mm viewing
            distance of the sweep).
        point_spacing_mm: Poisson-disk radius of the patch points (the even resampling);
            1.0 mm gives about 400 points to a 17 mm patch.
        target_triangles: the mesh is decimated to this size when marching cubes gives more.
        taubin_iterations: Taubin smoothing passes (lambda 0.5, mu -0.53); 0 disables it.
        min_lumen_ml: a smaller internal air component is not a distended colon.
        fold_curvature_per_mm: without fold annotations, a patch is a fold when the surface
            at its centre bends away from the lumen more sharply than this (1 / crest radius).
        fold_match_mm: with fold annotations, how far along the colon (arc length) a patch
            centre may sit from a fold's ridge and still be that fold.
        seed: seeds the surface sampling; the same seed gives the same bytes.
    """

    air_threshold_hu: float = -800.0
    surface_level_hu: float = -500.0
    n_patches: int = 370
    patch_radius_mm: float = 17.0
    point_spacing_mm: float = 1.0
    target_triangles: int = 300_000
    taubin_iterations: int = 5
    min_lumen_ml: float = 0.5
    fold_curvature_per_mm: float = 0.12
    fold_match_mm: float = 5.0
    seed: int = 0

    def __post_init__(self) -> None:
        """Values no run can use are an :class:`InputError` naming the setting (its CLI
        option where it has one), before any work."""
        if not self.air_threshold_hu < self.surface_level_hu:
            raise InputError("--air-threshold", f"air threshold {self.air_threshold_hu} HU must lie "
                             f"below the surface level {self.surface_level_hu} HU")
        if not is_whole(self.n_patches) or self.n_patches < 1:
            raise InputError("--patches", f"need at least one patch, got {self.n_patches}")
        if not 0 < self.patch_radius_mm < float("inf"):
            raise InputError("--patch-radius", f"must be a finite radius > 0 mm, got {self.patch_radius_mm}")
        if not self.point_spacing_mm > 0 or self.point_spacing_mm >= self.patch_radius_mm:
            raise InputError("point_spacing_mm", f"must be in (0, patch radius), got {self.point_spacing_mm}")
        if not is_whole(self.seed) or not self.seed >= 0:
            raise InputError("seed", f"must be a whole number >= 0, got {self.seed}")
        if (not is_whole(self.target_triangles) or self.target_triangles < 1000
                or not is_whole(self.taubin_iterations) or self.taubin_iterations < 0):
            raise InputError("settings", "target_triangles must be >= 1000 and taubin_iterations >= 0")
        if not (math.isfinite(self.min_lumen_ml) and self.min_lumen_ml >= 0):
            raise InputError("min_lumen_ml", f"must be a finite volume >= 0 ml, got {self.min_lumen_ml}")
        for name in ("fold_curvature_per_mm", "fold_match_mm"):
            if not 0 < getattr(self, name) < float("inf"):
                raise InputError(name, f"must be finite and > 0, got {getattr(self, name)}")

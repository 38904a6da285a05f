"""One OC cloud against one patch set: what every method reads, and what they share.

The shared multi-start (:mod:`init`) and CPD's coarse stage (:mod:`cpd_search`; ``cpd``,
``pycpd`` and the matcher all carry it on) are computed once per problem, on first use.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import TYPE_CHECKING

import numpy as np

from colonmatch.registration.cpd_search import Coarse, coarse_stage
from colonmatch.registration.init import initial_transforms
from colonmatch.registration.parallel import parallel_map
from colonmatch.registration.settings import ScoreSettings
from colonmatch.registration.surface import Surface

if TYPE_CHECKING:
    from colonmatch.ctc.store import PatchSet


@dataclasses.dataclass(frozen=True)
class CoarseStage:
    """CPD's coarse stage on every patch (see :func:`cpd_search.coarse_stage`)."""

    results: tuple[Coarse, ...]     # (P,) the kept starts of each patch
    time_s: np.ndarray              # (P,) wall time per patch


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """The OC cloud, its viewing direction, the P patches, the dense surface, the settings.

    Attributes:
        source: (M, 3) the OC cloud, OC frame.
        source_dir: (3,) its viewing direction (:func:`init.viewing_direction`).
        patches: a ``PatchSet`` (or an object with its fields).
        surface: closest points on the dense CTC surface (None: methods that need none).
        settings: every method's settings.
        faces_camera: ``source_dir`` comes from normals oriented to the camera (signed).
        cameras: (C, 3) the scope's positions in the source frame (the poses of the frames
            the cloud came from), or None: the matcher keeps them inside the lumen.
    """

    source: np.ndarray
    source_dir: np.ndarray
    patches: PatchSet
    surface: Surface | None
    settings: ScoreSettings
    faces_camera: bool = False
    cameras: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.patches.centers_mm)

    def target(self, i: int) -> np.ndarray:
        """(N_i, 3) points of patch i, CTC mm."""
        return np.asarray(self.patches.points(i), float)

    def target_normals(self, i: int) -> np.ndarray:
        """(N_i, 3) normals of patch i's points, into the lumen."""
        return np.asarray(self.patches.point_normals(i), float)

    @property
    def polyp_patches(self) -> np.ndarray:
        """Indices of the polyp patches (every method refines them, whatever their cost)."""
        return np.flatnonzero(np.asarray(self.patches.polyp_ids) >= 0)

    def seed_of(self, i: int) -> int:
        return int(np.random.SeedSequence([self.settings.seed, i]).generate_state(1)[0])

    @functools.cached_property
    def starts(self) -> tuple[np.ndarray, ...]:
        """(P,) the shared multi-start: (K, 4, 4) similarities CTC <- OC per patch."""
        return tuple(initial_transforms(self.source, self.target(i), source_dir=self.source_dir,
                                        target_normal=self.patches.normals[i],
                                        settings=self.settings.init)
                     for i in range(self.n))

    @functools.cached_property
    def coarse(self) -> CoarseStage:
        """CPD's coarse stage from the shared starts, every patch."""
        st = self.settings

        def one(i):
            return coarse_stage(self.target(i), self.source, self.starts[i], cpd=st.cpd,
                                search=st.search, seed=self.seed_of(i))
        results, time_s = parallel_map(one, range(self.n), settings=st, desc="cpd coarse")
        return CoarseStage(tuple(results), time_s)

    def closest_fitness(self, i: int, T: np.ndarray) -> tuple[float, float]:
        """(RMS closest-point distance in mm, share within ``inlier_mm``) of the cloud
        aligned by T (4, 4) on patch i."""
        from scipy.spatial import cKDTree

        from colonmatch.transforms import apply_T

        d, _ = cKDTree(self.target(i)).query(apply_T(T, self.source))
        return float(np.sqrt(np.mean(d**2))), float(np.mean(d < self.settings.inlier_mm))

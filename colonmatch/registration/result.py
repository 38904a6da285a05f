"""What every registration method returns, so that all methods share one table."""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.transforms import similarity_scale


@dataclasses.dataclass(frozen=True)
class RegistrationResult:
    """One source cloud registered to one target patch.

    Attributes:
        T_target_source: (4, 4) similarity, target (CTC mm) <- source (OC frame).
        sigma_mm: the matching cost in target mm: sqrt(sigma2) at convergence for CPD
            (the paper's eq. 3), an RMS closest-point residual for the ICP baselines, the
            robust surface residual for the matcher.
        n_iterations: iterations of the winning start (all stages together).
        converged: whether the winning start met its tolerance before max_iterations.
        fitness: fraction of source points with a target point within the inlier distance.
        time_s: wall time spent on this patch (all starts).
        start: index of the winning initial transform.
    """

    T_target_source: np.ndarray
    sigma_mm: float
    n_iterations: int
    converged: bool
    fitness: float
    time_s: float
    start: int = -1

    @property
    def scale(self) -> float:
        """Scale of T_target_source (target mm per source unit)."""
        return float(similarity_scale(self.T_target_source))

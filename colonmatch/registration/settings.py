"""The scoring settings (every method's knobs in one frozen dataclass) and the scale rule.

:func:`resolve_score_settings` is the one place that turns "the OC cloud is metric" into
settings: ``run``, ``score``, ``rescore`` and ``batch`` all go through it, so that "scale
fixed" means scale 1 for every method and every patch.
"""

from __future__ import annotations

import dataclasses

from colonmatch.registration.cpd import CPDSettings
from colonmatch.registration.cpd_search import SearchSettings
from colonmatch.registration.icp import ICPSettings
from colonmatch.registration.init import InitSettings
from colonmatch.registration.matcher import MatcherSettings
from colonmatch.settings import is_whole


@dataclasses.dataclass(frozen=True)
class ScoreSettings:
    """All tuning of the scoring stage, one place; saved with every score folder."""

    cpd: CPDSettings = CPDSettings()
    search: SearchSettings = SearchSettings()
    init: InitSettings = InitSettings()
    icp: ICPSettings = ICPSettings()
    matcher: MatcherSettings = MatcherSettings()
    inlier_mm: float = 2.0          # fitness of CPD: share of points with a patch point nearer
    seed: int = 0
    workers: int | None = None      # threads; None: the machine's cores (same bytes for any)
    progress: bool = True

    def __post_init__(self) -> None:
        from colonmatch.errors import InputError

        if self.workers is not None and (not is_whole(self.workers) or self.workers < 1):
            raise InputError("--workers", f"must be a whole number >= 1 (threads), got {self.workers!r}")
        if not is_whole(self.seed) or self.seed < 0:
            raise InputError("--seed", f"must be a whole number >= 0, got {self.seed!r}")
        if not 0 < self.inlier_mm < float("inf"):
            raise InputError("inlier_mm", f"must be a finite distance > 0 mm, got {self.inlier_mm!r}")


def resolve_score_settings(settings: ScoreSettings = ScoreSettings(), *,
                           metric: bool) -> ScoreSettings:
    """``settings`` as run on a cloud that is metric (in mm: given poses) or not (tracked).

    Metric: no method changes scale. The multi-start keeps scale 1, CPD and every ICP solve
    for a rotation and translation only, and the matcher's local search takes no scale steps.
    Not metric: ``settings`` as given (each method estimates the scale).
    """
    if not metric:
        return settings
    r = dataclasses.replace
    return r(settings, cpd=r(settings.cpd, scale=False), init=r(settings.init, scale=False),
             icp=r(settings.icp, scale=False),
             matcher=r(settings.matcher, icp_scale=False, shift_scales=()))

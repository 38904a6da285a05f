"""All settings of the reconstruction (:class:`ReconSettings`): each stage's own dataclass
and the few that join them. Saved resolved in every ``reconstruction.json``
(:mod:`colonmatch.recon.record`), from which ``colonmatch reconstruct --config`` runs the
same again."""

from __future__ import annotations

import dataclasses

from colonmatch.errors import InputError
from colonmatch.recon.frames import FrameSettings
from colonmatch.recon.fusion import FusionSettings
from colonmatch.recon.planesweep import SweepSettings
from colonmatch.recon.tracking.settings import TrackingSettings


@dataclasses.dataclass(frozen=True)
class ReconSettings:
    """All reconstruction settings; defaults are the paper's configuration, but for the cost.

    Attributes:
        frames, tracking, sweep, fusion: the stages' own settings.
        ref_stride: a depth map every ``ref_stride`` frames.
        depth_margin: the estimated range is widened to near / m, far · m.
        seed: seeds every random step (RANSAC, outlier removal).
    """

    frames: FrameSettings = FrameSettings()
    tracking: TrackingSettings = TrackingSettings()
    # ZNCC, not the paper's variance (eq. 1-2): the scope's light moves with it, so brightness
    # changes between views and the variance fails (paper phantom: 0.26 vs 0.95 mm median).
    sweep: SweepSettings = SweepSettings(cost="zncc")
    fusion: FusionSettings = FusionSettings()
    ref_stride: int = 4
    depth_margin: float = 1.3
    seed: int = 0

    def __post_init__(self) -> None:
        from numbers import Integral

        def whole(v) -> bool:
            return isinstance(v, Integral) and not isinstance(v, bool)

        if not whole(self.ref_stride) or self.ref_stride < 1:
            raise InputError("--stride", f"must be a whole number >= 1 (a depth map every STRIDE "
                             f"frames), got {self.ref_stride!r}")
        if not whole(self.seed) or self.seed < 0:
            raise InputError("--seed", f"must be a whole number >= 0, got {self.seed!r}")
        if not 1.0 <= self.depth_margin < float("inf"):
            raise InputError("depth_margin", f"must be >= 1 (it widens the depth range), "
                             f"got {self.depth_margin!r}")

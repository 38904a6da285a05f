"""The σ table in memory: every method's σ per patch (:class:`ScoreTable`), and the rank of σ.

What :func:`colonmatch.scoring.score` returns and :mod:`colonmatch.scoring.store` writes and
reads back; the answers drawn from it are :mod:`colonmatch.scoring.answers`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.registration.settings import ScoreSettings


def rank_of(sigma: np.ndarray) -> np.ndarray:
    """(P,) int ranks of σ, 1 = lowest; ties keep patch order, NaN ranks last."""
    sigma = np.asarray(sigma, float)
    r = np.empty(len(sigma), np.int64)
    r[np.argsort(np.where(np.isfinite(sigma), sigma, np.inf), kind="stable")] = np.arange(
        1, len(sigma) + 1)
    return r


@dataclasses.dataclass(frozen=True)
class MethodScores:
    """One method's results over the P patches.

    Attributes:
        name: the method (``matcher``, ``cpd``, ...).
        sigma: (P,) matching cost in CTC mm (the σ of docs/design.md).
        fitness: (P,) share of the OC cloud within the inlier distance of the patch.
        T_ct_oc: (P, 4, 4) the fitted similarity CT ← OC per patch, or None when not stored.
        time_s: wall time of the method over all patches.
    """

    name: str
    sigma: np.ndarray
    fitness: np.ndarray
    T_ct_oc: np.ndarray | None
    time_s: float

    @property
    def rank(self) -> np.ndarray:
        return rank_of(self.sigma)

    @property
    def sigma_over_min(self) -> np.ndarray:
        return self.sigma / np.nanmin(self.sigma)

    @property
    def best(self) -> int:
        """Patch index of the lowest σ."""
        return int(np.argmin(self.rank))

    def top(self, k: int) -> np.ndarray:
        """(≤ k,) patch indices, lowest σ first."""
        return np.argsort(self.rank, kind="stable")[:k]


@dataclasses.dataclass(frozen=True)
class ScoreTable:
    """Every method's σ per patch, with the patches' identity and the settings as run.

    Attributes:
        methods: one :class:`MethodScores` per method, in the order scored.
        centers_mm: (P, 3) patch centres, CT physical mm.
        labels: (P,) ``polyp`` / ``fold`` / ``wall``.
        polyp_ids: (P,) the reported polyp of each patch, -1 when none.
        settings: method → the :class:`ScoreSettings` it was scored with, as run (scale rule
            applied; threads and progress bar, which change no result, as 1 and off).
    """

    methods: tuple[MethodScores, ...]
    centers_mm: np.ndarray
    labels: np.ndarray
    polyp_ids: np.ndarray
    settings: dict[str, ScoreSettings]

    @property
    def method_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.methods)

    def __getitem__(self, method: str) -> MethodScores:
        for m in self.methods:
            if m.name == method:
                return m
        raise KeyError(f"unknown method {method!r}; valid: {', '.join(self.method_names)}")

    def replaced(self, other: ScoreTable) -> ScoreTable:
        """This table with ``other``'s methods added or replacing those of the same name."""
        new = {m.name: m for m in other.methods}
        kept = tuple(new.pop(m.name, m) for m in self.methods)
        return dataclasses.replace(self, methods=kept + tuple(new.values()),
                                   settings={**self.settings, **other.settings})

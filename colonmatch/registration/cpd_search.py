"""Multi-start, coarse-to-fine rigid CPD over many patches, with pruning.

The recipe: every start for a few iterations on subsampled clouds, the
best ``keep`` starts on to convergence at full resolution. Across patches, only those that
can still win (and every polyp patch) are refined; the others keep their coarse sigma.
``prune=False`` refines every patch: the exhaustive run the benchmark compares against.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.registration.cpd import (
    CPDSettings,
    Normalization,
    cpd_iterate,
    denormalize,
    state_from_T,
)


@dataclasses.dataclass(frozen=True)
class SearchSettings:
    """Coarse-to-fine settings. Coarse sigma is that of the subsampled clouds."""

    coarse_source: int = 150        # source points in the coarse stage
    coarse_target: int = 250        # patch points in the coarse stage
    coarse_iterations: int = 15
    keep: int = 4                   # starts carried on (2 lost the true basin in a test)
    mid_source: int = 500           # an intermediate level before full resolution
    mid_target: int = 600
    prune: bool = True
    prune_top: int = 5              # always refine the best few coarse patches ...
    prune_ratio: float = 1.1        # ... and all within this factor of the best coarse sigma


@dataclasses.dataclass(frozen=True)
class Coarse:
    """Outcome of the coarse stage for one patch."""

    T: np.ndarray             # (keep, 4, 4) best starts, target <- source, raw units
    sigma: np.ndarray         # (keep,) coarse sigma, target units, ascending
    sigma2n: np.ndarray       # (keep,) sigma2 to carry on, normalised by the patch RMS
    start: np.ndarray         # (keep,) start indices
    n_iterations: int


@dataclasses.dataclass(frozen=True)
class Refined:
    T: np.ndarray             # (4, 4)
    sigma: float
    n_iterations: int
    converged: bool
    start: int


def _subsample(P: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return P if len(P) <= n else P[rng.choice(len(P), n, replace=False)]


def _run(X: np.ndarray, Y: np.ndarray, T: np.ndarray, sigma: np.ndarray | None,
         cpd: CPDSettings, iterations: int | None):
    """CPD from raw-unit starts ``T`` (B, 4, 4); ``sigma`` (B,) in target units or None."""
    nx, ny = Normalization.of(X), Normalization.of(Y)
    Xn, Yn = nx.apply(X), ny.apply(Y)
    Tn = nx.matrix @ T @ np.linalg.inv(ny.matrix)
    s2 = None if sigma is None else (sigma / nx.scale) ** 2
    st = cpd_iterate(Xn, Yn, state_from_T(Tn, Xn, Yn, s2), cpd, max_iterations=iterations)
    return denormalize(st.T, nx, ny), np.sqrt(st.sigma2) * nx.scale, st


def coarse_stage(target: np.ndarray, source: np.ndarray, T_starts: np.ndarray, *,
                 cpd: CPDSettings, search: SearchSettings, seed: int) -> Coarse:
    """All starts, ``coarse_iterations`` each, on subsampled clouds; keep the best."""
    rng = np.random.default_rng(seed)
    X = _subsample(target, search.coarse_target, rng)
    Y = _subsample(source, search.coarse_source, rng)
    T, sig, st = _run(X, Y, T_starts, None, cpd, search.coarse_iterations)
    order = np.argsort(sig)[: search.keep]
    return Coarse(T[order], sig[order], st.sigma2[order], order, int(st.n_iterations.max()))


def refine_stage(target: np.ndarray, source: np.ndarray, coarse: Coarse, *,
                 cpd: CPDSettings, search: SearchSettings, seed: int) -> Refined:
    """The kept starts to convergence: an intermediate level, then full resolution."""
    rng = np.random.default_rng(seed + 1)
    X = _subsample(target, search.mid_target, rng)
    Y = _subsample(source, search.mid_source, rng)
    T, sig, st = _run(X, Y, coarse.T, coarse.sigma, cpd, None)
    n_it = st.n_iterations + coarse.n_iterations
    if len(X) < len(target) or len(Y) < len(source):
        T, sig, st = _run(np.asarray(target, float), np.asarray(source, float), T, sig, cpd,
                          None)
        n_it = n_it + st.n_iterations
    b = int(np.argmin(sig))
    return Refined(T[b], float(sig[b]), int(n_it[b]), bool(st.converged[b]),
                   int(coarse.start[b]))


def select_for_refinement(coarse_sigma: np.ndarray, always: np.ndarray,
                          search: SearchSettings) -> np.ndarray:
    """Indices of patches that can still win: the best few, those near the best, ``always``."""
    if not search.prune:
        return np.arange(len(coarse_sigma))
    order = np.argsort(coarse_sigma)
    keep = set(order[: search.prune_top].tolist())
    keep |= set(np.flatnonzero(coarse_sigma <= search.prune_ratio * coarse_sigma.min()).tolist())
    keep |= set(np.asarray(always, int).tolist())
    return np.array(sorted(keep), int)

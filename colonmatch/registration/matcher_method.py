"""The matcher over a :class:`Problem` (the maths is :mod:`matcher`): CPD's coarse starts,
trimmed ICP onto the dense surface for the patches that can still win, then a local search
and ICP with every source point for the best few; every alignment scored by
:func:`matcher.surface_cost`."""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.registration.init import lateral_extent
from colonmatch.registration.matcher import PatchView, local_search, surface_cost, surface_icp
from colonmatch.registration.parallel import parallel_map
from colonmatch.registration.problem import Problem
from colonmatch.registration.result import RegistrationResult


@dataclasses.dataclass(frozen=True)
class Alignment:
    """One alignment of the cloud on a patch and its :func:`matcher.surface_cost`."""

    cost: float                 # mm, at the common scale s_ref
    fitness: float
    T: np.ndarray               # (4, 4) CTC <- OC


@dataclasses.dataclass(frozen=True)
class RankedStarts:
    """A patch's starts scored as they stand: the best one, and those ICP refines."""

    best: Alignment
    order: np.ndarray           # indices into the patch's starts


class _Scorer:
    """The matcher's cost and ICP on one problem, at one common scale ``s_ref``."""

    def __init__(self, problem: Problem):
        p, ms = problem, problem.settings.matcher
        self.problem, self.ms = p, ms
        # One common scale for the cost: a full patch disc seen as the cloud is seen.
        self.s_ref = (float(p.patches.radius_mm) / np.sqrt(2)
                      / lateral_extent(p.source, p.source_dir))
        rng = np.random.default_rng(p.settings.seed)
        self.small = p.source[rng.choice(len(p.source), min(ms.score_source, len(p.source)),
                                         replace=False)]
        # Every cost of patch i reads its view: built once.
        self.views = [PatchView(p.target(i), p.target_normals(i),
                                p.source_dir if p.faces_camera else None) for i in range(p.n)]

    def cost(self, i: int, T: np.ndarray, source: np.ndarray) -> Alignment:
        c, fit = surface_cost(self.problem.surface, source, T, settings=self.ms,
                              s_ref=self.s_ref, patch=self.views[i])
        return Alignment(c, fit, T)

    def icp(self, T0: np.ndarray, source: np.ndarray, iterations: int) -> np.ndarray:
        return surface_icp(self.problem.surface, source, T0, settings=self.ms,
                           iterations=iterations)

    def starts(self, i: int) -> np.ndarray:
        """(B, 4, 4) CPD's coarse alignments, then (``raw_starts``) the shared starts: on a
        tall polyp seen from the side CPD is pulled by the flank the view does not hold (its
        sigma counts it), while ICP onto the surface from a start is not."""
        T_cpd = self.problem.coarse.results[i].T
        return np.concatenate([T_cpd, self.problem.starts[i]]) if self.ms.raw_starts else T_cpd

    def rank_starts(self, i: int) -> RankedStarts:
        """The starts as they stand, no ICP yet."""
        Ts = self.starts(i)
        costs = [self.cost(i, T0, self.small) for T0 in Ts]
        c = np.array([a.cost for a in costs])
        n_cpd = len(self.problem.coarse.results[i].T)
        # The best of each kind: a raw start's unrefined cost is no fair rival to CPD's.
        order = np.concatenate([np.argsort(c[:n_cpd])[: self.ms.icp_starts],
                                n_cpd + np.argsort(c[n_cpd:])[: self.ms.raw_top]])
        return RankedStarts(costs[int(order[np.argmin(c[order])])], order)

    def refine(self, i: int, ranked: RankedStarts) -> Alignment:
        """Trimmed ICP of the subsampled cloud from each ranked start; the lowest cost."""
        Ts = self.starts(i)
        best = None
        for k in ranked.order:
            a = self.cost(i, self.icp(Ts[k], self.small, self.ms.icp_iterations), self.small)
            if best is None or a.cost < best.cost:
                best = a
        return best

    def final(self, i: int, a: Alignment) -> Alignment:
        """The local search from ``a`` (:func:`matcher.local_search`), then ICP with every
        source point; scored with every source point."""
        p = self.problem
        T = local_search(p.surface, self.small, a.T, a.cost,
                         lambda T1: self.cost(i, T1, self.small).cost, p.patches.normals[i],
                         settings=self.ms, radius_mm=float(p.patches.radius_mm))
        return self.cost(i, self.icp(T, p.source, self.ms.final_iterations), p.source)


class MatcherMethod:
    """Default: CPD coarse multi-start, trimmed ICP on the dense surface, robust cost."""

    name = "matcher"

    def run(self, problem: Problem) -> list[RegistrationResult]:
        st, ms = problem.settings, problem.settings.matcher
        coarse = problem.coarse
        sc = _Scorer(problem)
        polyps = set(problem.polyp_patches.tolist())
        # Every patch's starts, scored as they stand.
        ranked, t_rank = parallel_map(sc.rank_starts, range(problem.n), settings=st,
                                      desc="matcher pre")
        # ICP for the best few by that score (and the polyp patches); the rest are far behind.
        pre_cost = np.array([r.best.cost for r in ranked])
        cand = set(np.argsort(pre_cost)[: ms.icp_top].tolist()) | polyps
        res, t_res = parallel_map(
            lambda i: sc.refine(i, ranked[i]) if i in cand else ranked[i].best,
            range(problem.n), settings=st, desc="matcher")
        # The local search and full-resolution ICP for the best few after ICP.
        cost = np.array([a.cost for a in res])
        top = sorted(set(np.argsort(cost)[: ms.final_top].tolist()) | polyps)
        fin, t_fin = parallel_map(lambda i: sc.final(i, res[i]), top, settings=st,
                                  desc="matcher final")
        fin = {i: (a, t) for i, a, t in zip(top, fin, t_fin, strict=True)}
        out = []
        for i in range(problem.n):
            a, t = res[i], t_res[i] + t_rank[i]
            n_it = coarse.results[i].n_iterations + ms.icp_iterations
            if i in fin:
                a, t2 = fin[i]
                t += t2
                n_it += ms.final_iterations
            out.append(RegistrationResult(a.T, float(a.cost), int(n_it), True, float(a.fitness),
                                          float(t + coarse.time_s[i]),
                                          int(coarse.results[i].start[0])))
        return out

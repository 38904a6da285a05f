"""The matcher over a :class:`Problem` (the maths is :mod:`matcher`): CPD's coarse starts,
trimmed ICP onto the dense surface for the patches that can still win, then a local search
and ICP with every source point for the best few; every alignment scored by
:func:`matcher.surface_cost`."""

from __future__ import annotations

import dataclasses

import numpy as np

from colonmatch.registration.init import lateral_extent
from colonmatch.registration.matcher import PatchView, local_search, surface_cost, surface_icp
from colonmatch.registration.parallel import batched_map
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
    """The matcher's cost and ICP on one problem, at one common scale ``s_ref``.

    Every step takes a batch: alignments ``Ts`` (N, 4, 4) with the patch each belongs to
    (``owner``, N,), so that one surface query serves many patches.
    """

    def __init__(self, problem: Problem):
        p, ms = problem, problem.settings.matcher
        self.problem, self.ms = p, ms
        # One common scale for the cost: a full patch disc seen as the cloud is seen.
        self.s_ref = (float(p.patches.radius_mm) / np.sqrt(2)
                      / lateral_extent(p.source, p.source_dir))
        rng = np.random.default_rng(p.settings.seed)
        self.small = p.source[rng.choice(len(p.source), min(ms.score_source, len(p.source)),
                                         replace=False)]
        # The starts as they stand are ranked on fewer points (the first of ``small``, a
        # random subset too): ranking needs the order of rough fits, not their cost.
        self.tiny = self.small[: ms.rank_source]
        # Every cost of patch i reads its view: built once.
        self.views = [PatchView(p.target(i), p.target_normals(i),
                                p.source_dir if p.faces_camera else None) for i in range(p.n)]

    def costs(self, owner: np.ndarray, Ts: np.ndarray, source: np.ndarray) -> list[Alignment]:
        c, fit = surface_cost(self.problem.surface, source, Ts, settings=self.ms,
                              s_ref=self.s_ref, patches=[self.views[i] for i in owner],
                              cameras=self.problem.cameras)
        return [Alignment(float(ci), float(fi), T) for ci, fi, T in zip(c, fit, Ts, strict=True)]

    def icp(self, Ts: np.ndarray, source: np.ndarray, iterations: int) -> np.ndarray:
        return surface_icp(self.problem.surface, source, Ts, settings=self.ms,
                           iterations=iterations)

    def starts(self, i: int) -> np.ndarray:
        """(B, 4, 4) CPD's coarse alignments, then (``raw_starts``) the shared starts: on a
        tall polyp seen from the side CPD is pulled by the flank the view does not hold (its
        sigma counts it), while ICP onto the surface from a start is not."""
        T_cpd = self.problem.coarse.results[i].T
        return np.concatenate([T_cpd, self.problem.starts[i]]) if self.ms.raw_starts else T_cpd

    def rank_starts(self, patches: list[int]) -> list[RankedStarts]:
        """Each patch's starts as they stand, no ICP yet: ranked on ``tiny``, the best one
        scored on ``small`` like every refined alignment."""
        Ts = [self.starts(i) for i in patches]
        costs = self.costs(np.repeat(patches, [len(t) for t in Ts]), np.concatenate(Ts),
                           self.tiny)
        orders, a = [], 0
        for i, T in zip(patches, Ts, strict=True):
            c, a = np.array([x.cost for x in costs[a:a + len(T)]]), a + len(T)
            n_cpd = len(self.problem.coarse.results[i].T)
            # The best of each kind: a raw start's unrefined cost is no fair rival to CPD's.
            order = np.concatenate([np.argsort(c[:n_cpd])[: self.ms.icp_starts],
                                    n_cpd + np.argsort(c[n_cpd:])[: self.ms.raw_top]])
            orders.append((order, int(order[np.argmin(c[order])])))
        best = self.costs(np.array(patches), np.array([T[b] for T, (_, b) in
                                                       zip(Ts, orders, strict=True)]), self.small)
        return [RankedStarts(a, o) for a, (o, _) in zip(best, orders, strict=True)]

    def refine(self, jobs: list[tuple[int, RankedStarts]]) -> list[Alignment]:
        """Trimmed ICP of the subsampled cloud from each patch's ranked starts; the lowest
        cost of each patch. After ``icp_rank_after`` steps only the best ``icp_keep`` of a
        patch's 12 starts go on (30 % fewer queries): on the paper phantom every patch's
        lowest cost stayed the same to 1e-9. Keeping 4 lost the winning start of a large
        polyp's patch in ``test_scoring_score`` (sigma 0.90 -> 1.19 mm)."""
        ms = self.ms
        Ts = [self.starts(i)[r.order] for i, r in jobs]
        owner = np.repeat([i for i, _ in jobs], [len(t) for t in Ts])
        n_first = ms.icp_rank_after if 0 < ms.icp_keep and 0 < ms.icp_rank_after < \
            ms.icp_iterations else ms.icp_iterations
        T = self.icp(np.concatenate(Ts), self.small, n_first)
        if n_first < ms.icp_iterations:
            c = np.array([x.cost for x in self.costs(owner, T, self.small)])
            kept = np.concatenate([k[np.argsort(c[k], kind="stable")[: ms.icp_keep]]
                                   for k in (np.flatnonzero(owner == i) for i, _ in jobs)])
            owner = owner[kept]
            T = self.icp(T[kept], self.small, ms.icp_iterations - n_first)
        costs = self.costs(owner, T, self.small)
        out = []
        for i, _ in jobs:
            mine = [costs[k] for k in np.flatnonzero(owner == i)]
            out.append(mine[int(np.argmin([x.cost for x in mine]))])   # the first of ties
        return out

    def final(self, jobs: list[tuple[int, Alignment]]) -> list[Alignment]:
        """The local search from each alignment (:func:`matcher.local_search`), then ICP with
        every source point; scored with every source point."""
        p = self.problem
        idx = np.array([i for i, _ in jobs], int)
        T = local_search(p.surface, self.small, np.array([a.T for _, a in jobs]),
                         np.array([a.cost for _, a in jobs]),
                         lambda owner, Ts: np.array([x.cost for x in
                                                     self.costs(idx[owner], Ts, self.small)]),
                         p.patches.normals[idx], settings=self.ms,
                         radius_mm=float(p.patches.radius_mm))
        return self.costs(idx, self.icp(T, p.source, self.ms.final_iterations), p.source)


class MatcherMethod:
    """Default: CPD coarse multi-start, trimmed ICP on the dense surface, robust cost."""

    name = "matcher"

    def run(self, problem: Problem) -> list[RegistrationResult]:
        st, ms = problem.settings, problem.settings.matcher
        coarse = problem.coarse
        sc = _Scorer(problem)
        polyps = set(problem.polyp_patches.tolist())
        # Every patch's starts, scored as they stand.
        ranked, t_rank = batched_map(sc.rank_starts, range(problem.n), settings=st,
                                     desc="matcher pre", batch=8)
        # ICP for the best few by that score (and the polyp patches); the rest are far behind.
        pre_cost = np.array([r.best.cost for r in ranked])
        cand = sorted(set(np.argsort(pre_cost)[: ms.icp_top].tolist()) | polyps)
        refined, t_ref = batched_map(sc.refine, [(i, ranked[i]) for i in cand], settings=st,
                                     desc="matcher", batch=4)
        res, t_res = [r.best for r in ranked], np.zeros(problem.n)
        for i, a, t in zip(cand, refined, t_ref, strict=True):
            res[i], t_res[i] = a, t
        # The local search and full-resolution ICP for the best few after ICP.
        cost = np.array([a.cost for a in res])
        top = sorted(set(np.argsort(cost)[: ms.final_top].tolist()) | polyps)
        fin, t_fin = batched_map(sc.final, [(i, res[i]) for i in top], settings=st,
                                 desc="matcher final", batch=max(len(top), 1))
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

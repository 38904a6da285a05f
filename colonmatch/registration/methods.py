"""Registration methods by name: each scores one OC cloud against every CTC patch.

``get_method(name)`` is the factory; every method takes the same :class:`Problem` (the
cloud, the patches, the dense surface, the shared multi-start) and returns one
:class:`RegistrationResult` per patch. Patches are processed on ``workers`` threads (numpy
and Open3D release the GIL in their kernels) under a tqdm progress bar.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from colonmatch.errors import InputError
from colonmatch.registration.cpd_search import (
    Coarse,
    coarse_stage,
    refine_stage,
    select_for_refinement,
)
from colonmatch.registration.icp import icp
from colonmatch.registration.init import initial_transforms, lateral_extent
from colonmatch.registration.matcher import (
    PatchView,
    local_search,
    surface_cost,
    surface_icp,
)
from colonmatch.registration.result import RegistrationResult
from colonmatch.registration.settings import ScoreSettings
from colonmatch.registration.surface import Surface


@dataclasses.dataclass
class Problem:
    """One OC cloud against one patch set, with what the methods share (computed once)."""

    source: np.ndarray               # (M, 3) OC frame
    source_dir: np.ndarray           # (3,) viewing direction
    patches: object                  # PatchSet-like
    surface: Surface
    settings: ScoreSettings
    starts: list[np.ndarray] = dataclasses.field(default_factory=list)
    cache: dict = dataclasses.field(default_factory=dict)
    faces_camera: bool = False       # source_dir from normals oriented to the camera (signed)

    def __post_init__(self):
        if not self.starts:
            self.starts = [initial_transforms(self.source, self.target(i),
                                              source_dir=self.source_dir,
                                              target_normal=self.patches.normals[i],
                                              settings=self.settings.init)
                           for i in range(self.n)]

    @property
    def n(self) -> int:
        return len(self.patches.centers_mm)

    def target(self, i: int) -> np.ndarray:
        return np.asarray(self.patches.points(i), float)

    @property
    def polyp_patches(self) -> np.ndarray:
        return np.flatnonzero(np.asarray(self.patches.polyp_ids) >= 0)

    def seed_of(self, i: int) -> int:
        return int(np.random.SeedSequence([self.settings.seed, i]).generate_state(1)[0])


def parallel_map(fn: Callable, items: Sequence, *, settings: ScoreSettings, desc: str) -> list:
    """[fn(x) for x in items] on ``settings.workers`` threads, with a progress bar."""
    from threadpoolctl import threadpool_limits
    from tqdm import tqdm

    bar = tqdm(total=len(items), desc=desc, disable=not settings.progress, leave=False)
    # One BLAS thread per worker: OpenBLAS's own threads on top of ours oversubscribe the
    # cores (a 4-wide GEMM ran 10x slower with them).
    limit = threadpool_limits(1, "blas") if settings.workers > 1 else None
    try:
        if settings.workers <= 1:
            out = []
            for x in items:
                out.append(fn(x))
                bar.update()
            return out
        with ThreadPoolExecutor(settings.workers) as pool:
            futures = [pool.submit(fn, x) for x in items]
            for f in futures:
                f.add_done_callback(lambda _: bar.update())
            return [f.result() for f in futures]
    finally:
        bar.close()
        if limit is not None:
            limit.restore_original_limits()


def _timed(fn):
    def run(x):
        t = time.perf_counter()
        r = fn(x)
        return r, time.perf_counter() - t
    return run


def closest_fitness(problem: Problem, i: int, T: np.ndarray) -> tuple[float, float]:
    """(RMS closest-point distance in mm, share within inlier_mm) of the source on patch i."""
    from scipy.spatial import cKDTree

    from colonmatch.transforms import apply_T

    d, _ = cKDTree(problem.target(i)).query(apply_T(T, problem.source))
    return float(np.sqrt(np.mean(d**2))), float(np.mean(d < problem.settings.inlier_mm))


def coarse_all(problem: Problem) -> tuple[list[Coarse], np.ndarray]:
    """The CPD coarse stage for every patch (cached: cpd and the matcher share it)."""
    if "coarse" not in problem.cache:
        st = problem.settings

        def one(i):
            return coarse_stage(problem.target(i), problem.source, problem.starts[i],
                                cpd=st.cpd, search=st.search, seed=problem.seed_of(i))
        out = parallel_map(_timed(one), range(problem.n), settings=st, desc="cpd coarse")
        problem.cache["coarse"] = ([c for c, _ in out], np.array([t for _, t in out]))
    return problem.cache["coarse"]


class CPDMethod:
    """The paper's rigid CPD with scale; sigma = sqrt(sigma2) at convergence, CTC mm."""

    name = "cpd"

    def run(self, problem: Problem) -> list[RegistrationResult]:
        st = problem.settings
        coarse, t_coarse = coarse_all(problem)
        sigma0 = np.array([c.sigma[0] for c in coarse])
        chosen = select_for_refinement(sigma0, problem.polyp_patches, st.search)

        def one(i):
            return refine_stage(problem.target(i), problem.source, coarse[i], cpd=st.cpd,
                                search=st.search, seed=problem.seed_of(i))
        refined = dict(zip(chosen.tolist(),
                           parallel_map(_timed(one), chosen, settings=st, desc="cpd refine"),
                           strict=True))
        out = []
        for i, c in enumerate(coarse):
            if i in refined:
                r, t = refined[i]
                T, sig, n_it, conv, start = r.T, r.sigma, r.n_iterations, r.converged, r.start
            else:   # pruned: cannot win; its coarse sigma (of subsampled clouds) stands
                T, sig, n_it, conv, start = c.T[0], c.sigma[0], c.n_iterations, False, c.start[0]
                t = 0.0
            _, fit = closest_fitness(problem, i, T)
            out.append(RegistrationResult(T, float(sig), int(n_it), bool(conv), fit,
                                          float(t_coarse[i] + t), int(start)))
        return out


class PycpdMethod:
    """pycpd 2.0.0 (the reference), to convergence from the best coarse start of ``cpd``."""

    name = "pycpd"

    def run(self, problem: Problem) -> list[RegistrationResult]:
        from colonmatch.registration.pycpd_ref import pycpd_rigid

        coarse, t_coarse = coarse_all(problem)
        st = problem.settings

        def one(i):
            T, sig, its = pycpd_rigid(problem.target(i), problem.source,
                                      T_init=problem.starts[i][coarse[i].start[0]],
                                      w=st.cpd.w, max_iterations=st.cpd.max_iterations)
            return T[0], float(sig[0]), int(its[0])
        res = parallel_map(_timed(one), range(problem.n), settings=st, desc="pycpd")
        out = []
        for i, ((T, sig, its), t) in enumerate(res):
            _, fit = closest_fitness(problem, i, T)
            out.append(RegistrationResult(T, sig, its, its < st.cpd.max_iterations, fit,
                                          float(t + t_coarse[i]), int(coarse[i].start[0])))
        return out


class ICPMethod:
    """Open3D ICP from the shared starts; sigma = RMS closest-point distance in mm."""

    def __init__(self, name: str, kind: str):
        self.name, self.kind = name, kind

    def run(self, problem: Problem) -> list[RegistrationResult]:
        st = problem.settings
        s = dataclasses.replace(st.icp, kind=self.kind)
        dist = s.max_distance_frac * float(problem.patches.radius_mm)

        def one(i):
            return icp(problem.target(i), np.asarray(problem.patches.point_normals(i), float),
                       problem.source, problem.starts[i], max_distance_mm=dist, settings=s,
                       seed=problem.seed_of(i))
        res = parallel_map(_timed(one), range(problem.n), settings=st, desc=self.name)
        out = []
        for i, ((T, its, conv, fit, b), t) in enumerate(res):
            rms, _ = closest_fitness(problem, i, T)
            out.append(RegistrationResult(T, rms, its, conv, fit, t, b))
        return out


class MatcherMethod:
    """Default: CPD coarse multi-start, trimmed ICP on the dense surface, robust cost."""

    name = "matcher"

    def run(self, problem: Problem) -> list[RegistrationResult]:
        st = problem.settings
        ms = st.matcher
        coarse, t_coarse = coarse_all(problem)
        # One common scale for the cost: a full patch disc seen as the cloud is seen.
        s_ref = (float(problem.patches.radius_mm) / np.sqrt(2)
                 / lateral_extent(problem.source, problem.source_dir))
        rng = np.random.default_rng(st.seed)
        small = problem.source[rng.choice(len(problem.source),
                                          min(ms.score_source, len(problem.source)),
                                          replace=False)]

        @functools.cache      # every cost of patch i reads it: build it once per patch
        def patch_view(i):
            return PatchView(problem.target(i), np.asarray(problem.patches.point_normals(i), float),
                             problem.source_dir if problem.faces_camera else None)

        def cost_of(i, T, src):
            return surface_cost(problem.surface, src, T, settings=ms, s_ref=s_ref,
                                patch=patch_view(i))

        def icp_of(T0, src, iterations):
            return surface_icp(problem.surface, src, T0, settings=ms, iterations=iterations)

        def starts_of(i):
            # CPD's coarse alignments, and the shared starts themselves: on a tall polyp seen
            # from the side CPD is pulled by the flank the view does not hold (its sigma counts
            # it), while ICP onto the surface from a start is not.
            return (np.concatenate([coarse[i].T, problem.starts[i]]) if ms.raw_starts
                    else coarse[i].T)

        def precost(i):   # the starts as they stand, no ICP yet
            Ts = starts_of(i)
            cf = np.array([cost_of(i, T0, small) for T0 in Ts])
            c = cf[:, 0]
            n_cpd = len(coarse[i].T)
            # The best of each kind: a raw start's unrefined cost is no fair rival to CPD's.
            order = np.concatenate([np.argsort(c[:n_cpd])[: ms.icp_starts],
                                    n_cpd + np.argsort(c[n_cpd:])[: ms.raw_top]])
            b = int(order[np.argmin(c[order])])
            return (float(c[b]), float(cf[b, 1]), Ts[b]), order
        pre = parallel_map(_timed(precost), range(problem.n), settings=st, desc="matcher pre")
        pre_cost = np.array([p[0][0][0] for p in pre])
        cand = set(np.argsort(pre_cost)[: ms.icp_top].tolist()) | set(
            problem.polyp_patches.tolist())

        def one(i):
            if i not in cand:      # pruned: far behind on the coarse alignment already
                return pre[i][0][0]
            best = None
            Ts = starts_of(i)
            for k in pre[i][0][1]:
                T = icp_of(Ts[k], small, ms.icp_iterations)
                cost, fit = cost_of(i, T, small)
                if best is None or cost < best[0]:
                    best = (cost, fit, T)
            return best
        res = parallel_map(_timed(one), range(problem.n), settings=st, desc="matcher")
        cost = np.array([r[0][0] for r in res])
        top = set(np.argsort(cost)[: ms.final_top].tolist()) | set(problem.polyp_patches.tolist())

        def final(i):
            T = local_search(problem.surface, small, res[i][0][2], res[i][0][0],
                             lambda T1: cost_of(i, T1, small)[0], problem.patches.normals[i],
                             settings=ms, radius_mm=float(problem.patches.radius_mm))
            T = icp_of(T, problem.source, ms.final_iterations)
            return (*cost_of(i, T, problem.source), T)
        top = sorted(top)
        fin = dict(zip(top, parallel_map(_timed(final), top, settings=st, desc="matcher final"),
                       strict=True))
        out = []
        for i in range(problem.n):
            (c, fit, T), t = res[i]
            t += pre[i][1]
            n_it = coarse[i].n_iterations + ms.icp_iterations
            if i in fin:
                (c, fit, T), t2 = fin[i]
                t += t2
                n_it += ms.final_iterations
            out.append(RegistrationResult(T, float(c), int(n_it), True, float(fit),
                                          float(t + t_coarse[i]), int(coarse[i].start[0])))
        return out


_METHODS = {
    "matcher": MatcherMethod,
    "cpd": CPDMethod,
    "pycpd": PycpdMethod,
    "icp-point": lambda: ICPMethod("icp-point", "point"),
    "icp-plane": lambda: ICPMethod("icp-plane", "plane"),
    "gicp": lambda: ICPMethod("gicp", "gicp"),
}
METHOD_NAMES = tuple(_METHODS)


def get_method(name: str):
    """The method called ``name``; an unknown name is an InputError listing the valid ones."""
    if name not in _METHODS:
        raise InputError("--method", f"unknown method {name!r}; valid: {', '.join(METHOD_NAMES)}")
    return _METHODS[name]()

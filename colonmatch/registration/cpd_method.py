"""The CPD methods over a :class:`Problem`: ours (the paper's, multi-start and pruned) and
pycpd 2.0.0 (the reference), both from the shared coarse stage."""

from __future__ import annotations

import numpy as np

from colonmatch.registration.cpd_search import refine_stage, select_for_refinement
from colonmatch.registration.parallel import parallel_map
from colonmatch.registration.problem import Problem
from colonmatch.registration.result import RegistrationResult


class CPDMethod:
    """The paper's rigid CPD with scale; sigma = sqrt(sigma2) at convergence, CTC mm."""

    name = "cpd"

    def run(self, problem: Problem) -> list[RegistrationResult]:
        st = problem.settings
        coarse = problem.coarse
        sigma0 = np.array([c.sigma[0] for c in coarse.results])
        chosen = select_for_refinement(sigma0, problem.polyp_patches, st.search)

        def one(i):
            return refine_stage(problem.target(i), problem.source, coarse.results[i],
                                cpd=st.cpd, search=st.search, seed=problem.seed_of(i))
        values, time_s = parallel_map(one, chosen, settings=st, desc="cpd refine")
        refined = {int(i): (r, t) for i, r, t in zip(chosen, values, time_s, strict=True)}
        out = []
        for i, c in enumerate(coarse.results):
            if i in refined:
                r, t = refined[i]
                T, sig, n_it, conv, start = r.T, r.sigma, r.n_iterations, r.converged, r.start
            else:   # pruned: cannot win; its coarse sigma (of subsampled clouds) stands
                T, sig, n_it, conv, start = c.T[0], c.sigma[0], c.n_iterations, False, c.start[0]
                t = 0.0
            _, fit = problem.closest_fitness(i, T)
            out.append(RegistrationResult(T, float(sig), int(n_it), bool(conv), fit,
                                          float(coarse.time_s[i] + t), int(start)))
        return out


class PycpdMethod:
    """pycpd 2.0.0 (the reference), to convergence from the best coarse start of ``cpd``."""

    name = "pycpd"

    def run(self, problem: Problem) -> list[RegistrationResult]:
        from colonmatch.registration.pycpd_ref import pycpd_rigid

        st = problem.settings
        coarse = problem.coarse
        best_start = [int(c.start[0]) for c in coarse.results]

        def one(i):
            return pycpd_rigid(problem.target(i), problem.source,
                               T_init=problem.starts[i][best_start[i]], w=st.cpd.w,
                               max_iterations=st.cpd.max_iterations, scale=st.cpd.scale)
        res, t_res = parallel_map(one, range(problem.n), settings=st, desc="pycpd")
        out = []
        for i, (T, sig, its) in enumerate(res):
            _, fit = problem.closest_fitness(i, T[0])
            out.append(RegistrationResult(T[0], float(sig[0]), int(its[0]),
                                          int(its[0]) < st.cpd.max_iterations, fit,
                                          float(t_res[i] + coarse.time_s[i]), best_start[i]))
        return out

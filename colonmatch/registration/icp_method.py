"""The Open3D ICP baselines over a :class:`Problem`: point-to-point, point-to-plane, GICP."""

from __future__ import annotations

import dataclasses

from colonmatch.registration.icp import IcpKind, icp
from colonmatch.registration.parallel import parallel_map
from colonmatch.registration.problem import Problem
from colonmatch.registration.result import RegistrationResult
from colonmatch.threads import open3d_one_thread


class ICPMethod:
    """Open3D ICP from the shared starts; sigma = RMS closest-point distance in mm."""

    def __init__(self, name: str, kind: IcpKind):
        self.name, self.kind = name, kind

    def run(self, problem: Problem) -> list[RegistrationResult]:
        st = problem.settings
        s = dataclasses.replace(st.icp, kind=self.kind)
        dist = s.max_distance_frac * float(problem.patches.radius_mm)

        def one(i):
            return icp(problem.target(i), problem.target_normals(i), problem.source,
                       problem.starts[i], max_distance_mm=dist, settings=s,
                       seed=problem.seed_of(i))
        # Open3D on one thread per call, patches on our workers: its ICP merges per-thread
        # correspondences in scheduling order, which changed sigma from run to run.
        with open3d_one_thread():
            res, time_s = parallel_map(one, range(problem.n), settings=st, desc=self.name)
        out = []
        for i, ((T, its, conv, fit, b), t) in enumerate(zip(res, time_s, strict=True)):
            rms, _ = problem.closest_fitness(i, T)
            out.append(RegistrationResult(T, rms, its, conv, fit, float(t), b))
        return out

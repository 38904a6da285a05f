"""The matcher's local search: from a start off along the wall, it reaches the true pose."""

from __future__ import annotations

import numpy as np
import pytest

from colonmatch.registration.init import lateral_extent, viewing_direction
from colonmatch.registration.matcher import (
    MatcherSettings,
    PatchView,
    local_search,
    local_starts,
    surface_cost,
    surface_icp,
)
from colonmatch.registration.surface import Surface
from colonmatch.transforms import apply_T
from data_tools.synthetic.colon import cut_oc_view, extract_patches, synthetic_colon


@pytest.fixture(scope="module")
def colon():
    c = synthetic_colon(3, length_mm=110.0, n_polyps=2)
    return c, extract_patches(c, n_patches=40, radius_mm=15.0), Surface(c.mesh)


@pytest.mark.parametrize("polyp", [0, 1])
@pytest.mark.parametrize("shift_mm, scale", [(5.0, 1.1), (6.0, 0.9)])
def test_local_search_leaves_the_minimum_where_icp_stops(colon, polyp, shift_mm, scale):
    col, patches, surf = colon
    view = cut_oc_view(col.mesh, col.polyp_centers[polyp], col.polyp_normals[polyp], seed=5,
                       n_points=800, polyp=polyp)
    P, ms = view.points, MatcherSettings()
    vd = viewing_direction(P, view.normals)
    pv = PatchView(np.asarray(patches.points(polyp), float),
                   np.asarray(patches.point_normals(polyp), float), vd)
    s_ref = patches.radius_mm / np.sqrt(2) / lateral_extent(P, vd)

    def cost(T):
        return surface_cost(surf, P, T, settings=ms, s_ref=s_ref, patch=pv)[0]
    G = view.T_ct_oc
    c_true = apply_T(G, P).mean(0)
    normal = patches.normals[polyp]
    # The true pose moved along the wall and scaled: the start a one-sided view gives.
    T0 = local_starts(G, c_true, normal, delta=shift_mm, n_shifts=1, scales=())[0]
    T0 = local_starts(T0, c_true, normal, delta=0.0, n_shifts=0, scales=(scale,))[0]

    def off_mm(T):
        return float(np.linalg.norm(apply_T(T, P).mean(0) - c_true))

    def scale_error(T):
        return abs(np.cbrt(np.linalg.det(T[:3, :3]) / np.linalg.det(G[:3, :3])) - 1)
    T_icp = surface_icp(surf, P, T0, settings=ms, iterations=ms.icp_iterations)
    assert off_mm(T_icp) > 2.5                       # ICP alone stops in a side minimum
    T = local_search(surf, P, T_icp, cost(T_icp), cost, normal, settings=ms,
                     radius_mm=patches.radius_mm)
    assert off_mm(T) < 1.0
    assert scale_error(T) < 0.05
    assert cost(T) <= 1.01 * cost(G)

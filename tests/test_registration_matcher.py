"""The matcher's local search: from a start off along the wall, it reaches the true pose;
and its batched steps give what they give one alignment at a time."""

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
from tests.fixtures.synthetic.colon import cut_oc_view, extract_patches, synthetic_colon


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

    def costs(Ts):
        return surface_cost(surf, P, Ts, settings=ms, s_ref=s_ref, patches=[pv] * len(Ts))[0]

    def cost(T):
        return float(costs(T[None])[0])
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
    T_icp = surface_icp(surf, P, T0[None], settings=ms, iterations=ms.icp_iterations)[0]
    assert off_mm(T_icp) > 2.5                       # ICP alone stops in a side minimum
    T = local_search(surf, P, T_icp[None], [cost(T_icp)], lambda owner, Ts: costs(Ts),
                     normal[None], settings=ms, radius_mm=patches.radius_mm)[0]
    assert off_mm(T) < 1.0
    assert scale_error(T) < 0.05
    assert cost(T) <= 1.01 * cost(G)


def test_batched_steps_equal_one_at_a_time(colon):
    """A batch only shares the surface queries: each alignment's ICP and cost are those it
    gets alone (bit for bit), whatever else is in the batch."""
    col, patches, surf = colon
    view = cut_oc_view(col.mesh, col.polyp_centers[0], col.polyp_normals[0], seed=2,
                       n_points=500, polyp=0)
    P, ms = view.points, MatcherSettings()
    vd = viewing_direction(P, view.normals)
    G = view.T_ct_oc
    c = apply_T(G, P).mean(0)
    Ts = np.array(local_starts(G, c, patches.normals[0], delta=4.0, n_shifts=5,
                               scales=(0.9, 1.1)))
    pvs = [PatchView(np.asarray(patches.points(i), float),
                     np.asarray(patches.point_normals(i), float), vd) for i in range(len(Ts))]
    batch = surface_icp(surf, P, Ts, settings=ms, iterations=6)
    alone = np.concatenate([surface_icp(surf, P, T[None], settings=ms, iterations=6)
                            for T in Ts])
    np.testing.assert_array_equal(batch, alone)
    assert np.abs(batch - Ts).max() > 0.1                    # ICP moved them
    cb, fb = surface_cost(surf, P, batch, settings=ms, s_ref=1.0, patches=pvs)
    for k in range(len(Ts)):
        ck, fk = surface_cost(surf, P, batch[k:k + 1], settings=ms, s_ref=1.0,
                              patches=pvs[k:k + 1])
        assert (ck[0], fk[0]) == (cb[k], fb[k])

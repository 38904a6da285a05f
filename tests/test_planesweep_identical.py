"""The plane sweep's fast paths give the same bytes as the plain ones they replace."""

from __future__ import annotations

import numpy as np
import pytest

from colonmatch.recon.planesweep import inverse_depth_planes, sweep_operands
from colonmatch.recon.planesweep.costs import PlaneCost
from colonmatch.recon.planesweep.geometry import GEOMETRY_PLANES, footprint_spans
from colonmatch.transforms import look_at
from tests.fixtures.synthetic.scenes import bumpy_scene

W, H = 160, 96
K = np.array([[100.0, 0, (W - 1) / 2], [0, 100.0, (H - 1) / 2], [0, 0, 1]])


def _plane_cost(cost: str, n_planes: int) -> PlaneCost:
    scene = bumpy_scene(seed=2, distance_mm=30.0)
    n = 7
    T = np.stack([look_at(np.array([-3 + 6 * i / (n - 1), 0.3 * np.sin(i), -1 + 0.1 * i]),
                          np.array([0.0, 0.0, 30.0]), np.array([0.0, -1.0, 0.0]))
                  for i in range(n)])
    images = [scene.render(K, Ti, (W, H)) for Ti in T]
    ref, others = n // 2, [i for i in range(n) if i != n // 2]
    T_view_ref = np.stack([np.linalg.inv(T[i]) @ T[ref] for i in others])
    ops = [sweep_operands(im, cost, 7) for im in images]
    return PlaneCost(ops[ref], [ops[i] for i in others], K, T_view_ref,
                     inverse_depth_planes(18.0, 60.0, n_planes), cost=cost, window=7)


def _costs(plane_cost: PlaneCost, planes) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for p in planes:
        c, n = np.empty((H, W), np.float32), np.empty((H, W), np.uint8)
        plane_cost(p, c, n)
        out[p] = (c, n)
    return out


def test_uint16_sums_equal_float32_sums():
    """ZNCC sums its uint8 views in uint16; the float32 accumulation gives the same bytes."""
    fast = _plane_cost("zncc", 20)
    assert fast.sum16
    plain = fast.copy()
    plain.sum16 = False
    for (c1, n1), (c2, n2) in zip(_costs(fast, range(20)).values(),
                                  _costs(plain, range(20)).values(), strict=True):
        assert c1.tobytes() == c2.tobytes()
        np.testing.assert_array_equal(n1, n2)


@pytest.mark.parametrize("cost", ["variance", "zncc"])
def test_plane_costs_do_not_depend_on_the_order_of_the_planes(cost):
    """Geometry batches are fixed multiples of planes, shared by the threads' copies: a plane's
    cost is the same whichever plane was asked for before it."""
    n_planes = 2 * GEOMETRY_PLANES + 3
    forward = _costs(_plane_cost(cost, n_planes), range(n_planes))
    pc = _plane_cost(cost, n_planes)
    a, b = pc.copy(), pc.copy()          # two "threads" sharing the batches
    backward = _costs(a, range(n_planes - 1, -1, -2)) | _costs(b, range(n_planes - 2, -1, -2))
    for p in range(n_planes):
        assert forward[p][0].tobytes() == backward[p][0].tobytes()
        np.testing.assert_array_equal(forward[p][1], backward[p][1])


def _spans_reference(quads, h, w):
    """The spans' formula written plainly, one fresh array per step."""
    p = np.asarray(quads, float)
    e = np.roll(p, -1, axis=1) - p
    area = np.sum(p[..., 0] * np.roll(p[..., 1], -1, 1) - np.roll(p[..., 0], -1, 1) * p[..., 1], 1)
    sgn = np.where(area >= 0, 1.0, -1.0)[:, None, None]
    y = np.arange(h, dtype=float)[None, None, :]
    a = np.broadcast_to(-sgn * e[..., 1:2], (len(p), 4, h))
    b = sgn * (e[..., 0:1] * (y - p[..., 1:2]) + e[..., 1:2] * p[..., 0:1])
    with np.errstate(divide="ignore", invalid="ignore"):
        x = -b / a
    lo = np.max(np.where(a > 0, np.ceil(x - 1e-9), -np.inf), axis=1)
    hi = np.min(np.where(a < 0, np.floor(x + 1e-9), np.inf), axis=1)
    empty = np.any((a == 0) & (b < 0), axis=1)
    lo = np.clip(lo, 0, w).astype(np.int64)
    hi = np.clip(hi, -1, w - 1).astype(np.int64)
    ok = ~empty & (lo <= hi)
    return np.where(ok, lo, w), np.where(ok, hi, w - 1)


def test_footprint_spans_equal_the_plain_formula():
    rng = np.random.default_rng(5)
    for trial in range(60):
        n = int(rng.integers(1, 30))
        c = np.array([W / 2, H / 2]) + rng.normal(size=(n, 1, 2)) * [W / 3, H / 3]
        r = rng.uniform(5, 3 * W, (n, 1, 1))
        ang = (rng.uniform(0, 2 * np.pi, (n, 1)) + np.array([0, 0.5, 1, 1.5]) * np.pi
               + rng.uniform(-0.3, 0.3, (n, 4)))
        q = c + r * np.stack([np.cos(ang), np.sin(ang)], -1)
        if trial % 3 == 0:
            q = q[:, ::-1]                          # the other winding
        if trial % 4 == 0:
            q = np.round(q)                         # ties on pixel centres
        if trial % 5 == 0:
            q[:, 1, 1] = q[:, 0, 1]                 # an exactly horizontal edge
        for got, want in zip(footprint_spans(q, H, W), _spans_reference(q, H, W), strict=True):
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)

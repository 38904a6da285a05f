"""Residual colouring for the viewer: point-to-surface distances against known geometry, the
residual colour scale, and the symmetric σ-difference scale."""

from __future__ import annotations

import numpy as np
import pytest

from colonmatch.ctc.mesh import ColonMesh
from colonmatch.errors import InputError
from colonmatch.viewer.colors import NAN_RGB, colormap_lut
from colonmatch.viewer.residuals import (
    RESIDUAL_CAP_MM,
    DivergingScale,
    ResidualScale,
    _diverging_lut,
    difference_scale,
    point_residuals_mm,
    sigma_difference,
)


def _plane(z0=3.0, half=100.0):
    V = np.array([[-half, -half, z0], [half, -half, z0], [half, half, z0], [-half, half, z0]])
    return V, np.array([[0, 1, 2], [0, 2, 3]])


def _cube(h=10.0):
    V = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    F = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return V, np.array(F)


def test_residuals_of_points_at_known_offsets_from_a_plane():
    rng = np.random.default_rng(0)
    V, F = _plane(z0=3.0)
    h = rng.uniform(-5, 5, 200)
    pts = np.column_stack([rng.uniform(-60, 60, (200, 2)), 3.0 + h])
    d = point_residuals_mm(pts, V, F)
    assert d.dtype == np.float64 and d.shape == (200,)
    np.testing.assert_allclose(d, np.abs(h), atol=1e-4)


def test_residuals_to_a_closed_cube_faces_edges_corners_and_inside():
    V, F = _cube(10.0)
    pts = np.array([[0, 0, 13.0],       # 3 mm above a face
                    [0, 0, 5.0],        # inside: 5 mm from the nearest face
                    [13, 14, 0],        # beside an edge: √(3² + 4²)
                    [11, 12, 13],       # beyond a corner: √(1 + 4 + 9)
                    [0, 0, 10.0]])      # on the wall
    d = ColonMesh(V, F).distance(pts)
    np.testing.assert_allclose(d, [3.0, 5.0, 5.0, np.sqrt(14.0), 0.0], atol=1e-4)
    assert ColonMesh(V, F).distance(np.zeros((0, 3))).shape == (0,)
    with pytest.raises(InputError, match="faces"):
        ColonMesh(V, F + 8)


def test_residual_scale_runs_from_bright_on_the_wall_to_dark_at_the_cap():
    s = ResidualScale()
    assert s.cap_mm == RESIDUAL_CAP_MM == 2.0               # the matcher's cap
    lut = colormap_lut("viridis")
    c = s.rgb(np.array([0.0, 1.0, 2.0, 7.0, np.nan]))
    assert c[0].tolist() == lut[255].tolist()               # on the wall: the bright end
    assert c[2].tolist() == c[3].tolist() == lut[0].tolist()    # at and beyond the cap
    assert c[1].tolist() == lut[128].tolist()
    assert c[4].tolist() == list(NAN_RGB)
    text = s.legend(np.array([0.5, 1.0, 3.0, 4.0]))
    assert "0–2 mm" in text and "median 2.00 mm" in text and "50%" in text
    assert "linear-gradient" in s.legend_html()
    with pytest.raises(ValueError):
        ResidualScale(cap_mm=0.0)


def test_sigma_difference_is_the_log_ratio_with_nan_where_undefined():
    a = np.array([1.0, 2.0, 0.5, np.nan, 0.0, 3.0])
    b = np.array([1.0, 1.0, 1.0, 1.0, 1.0, np.inf])
    d = sigma_difference(a, b)
    np.testing.assert_allclose(d[:3], [0.0, np.log(2.0), -np.log(2.0)])
    assert np.isnan(d[3:]).all()
    np.testing.assert_allclose(sigma_difference(b[:3], a[:3]), -d[:3])     # antisymmetric
    with pytest.raises(ValueError, match="same patches"):
        sigma_difference(a, b[:3])


def test_difference_scale_is_symmetric_about_equal_sigma():
    rng = np.random.default_rng(1)
    diff = rng.normal(0.3, 0.4, 500)
    s = difference_scale(diff, names=("matcher", "cpd"))
    assert s.vmin == -s.vmax and s.vmax == pytest.approx(np.percentile(np.abs(diff), 95))
    d = rng.uniform(-2 * s.limit, 2 * s.limit, 1000)
    np.testing.assert_array_equal(s.normalise(d) + s.normalise(-d), 1.0)
    # Mirrored values take mirrored entries of the table; equal σ takes its middle.
    lut = _diverging_lut(s.cmap)
    idx = {tuple(c): k for k, c in enumerate(lut.tolist())}
    assert len(idx) == len(lut)                             # entries are distinct colours
    pos = np.array([idx[tuple(c)] for c in s.rgb(d).tolist()])
    neg = np.array([idx[tuple(c)] for c in s.rgb(-d).tolist()])
    np.testing.assert_array_equal(pos + neg, len(lut) - 1)
    assert idx[tuple(s.rgb(np.array([0.0]))[0].tolist())] == (len(lut) - 1) // 2
    # The a-better side is blue, the b-better side red; no σ is grey, not 'equal' white.
    blue, red = s.rgb(np.array([-s.limit, s.limit]))
    assert blue[2] > blue[0] and red[0] > red[2]
    assert s.rgb(np.array([np.nan]))[0].tolist() == list(NAN_RGB)
    assert "matcher lower" in s.legend() and "×1" in s.legend_html()
    # Nearly equal methods: the floor keeps the scale from magnifying noise.
    assert difference_scale(np.full(10, 1e-4)).limit == pytest.approx(np.log(1.05))
    assert difference_scale(np.array([np.nan])).limit == pytest.approx(np.log(1.05))
    with pytest.raises(ValueError):
        DivergingScale(0.0)

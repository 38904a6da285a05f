"""Residuals of a registration, for colouring: each registered OC point's distance to the CTC
surface, and the σ of two methods against each other over the colon.

A registered point far from the wall is one the fit did not explain; the matcher's cost caps
the distance at :data:`RESIDUAL_CAP_MM` (``MatcherSettings.cap_mm``), so the colour scale ends
there too. The σ difference is ``log(σ_a / σ_b)`` per patch, on a diverging scale symmetric
about 0 (equal σ); the viewer spreads it over the mesh with
:func:`colonmatch.scoring.vertex_sigma.patch_interpolation`
(``interp(sigma_difference(a, b))``).
"""

from __future__ import annotations

import dataclasses
import html

import numpy as np

from colonmatch.ctc.mesh import ColonMesh
from colonmatch.registration.matcher import MatcherSettings
from colonmatch.viewer.colors import NAN_RGB, ColorScale

__all__ = ["RESIDUAL_CAP_MM", "DivergingScale", "ResidualScale", "difference_scale",
           "point_residuals_mm", "sigma_difference"]

RESIDUAL_CAP_MM = MatcherSettings().cap_mm


def point_residuals_mm(points_ct: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(M,) unsigned distance of each registered OC point (``T_ct_oc`` applied, CT mm) to the
    CTC surface (V, 3) / (F, 3); one-off form of :meth:`colonmatch.ctc.mesh.ColonMesh.distance`
    (keep one ``ColonMesh`` per colon to query it for every patch and method)."""
    return ColonMesh(vertices, faces).distance(points_ct)


def _bar_html(rgb, values: np.ndarray, ticks: list[tuple[float, str]], lo: float, hi: float,
              caption: str) -> str:
    """A horizontal colour bar (colours of ``values`` evenly along it) with tick labels at
    their positions in [lo, hi], for ``gui.add_html``."""
    colors = rgb(values)
    stops = ", ".join(f"rgb({c[0]},{c[1]},{c[2]}) {100 * i / (len(values) - 1):.0f}%"
                      for i, c in enumerate(colors))
    labels = "".join(f'<span style="position:absolute;left:{100 * (v - lo) / (hi - lo):.1f}%;'
                     f'transform:translateX(-50%)">{html.escape(t)}</span>' for v, t in ticks)
    return (f'<div style="font-size:0.8em;padding:0 1em"><div>{html.escape(caption)}</div>'
            f'<div style="height:14px;border-radius:3px;background:linear-gradient(to right, '
            f'{stops})"></div><div style="position:relative;height:1.2em">{labels}</div></div>')


@dataclasses.dataclass(frozen=True)
class ResidualScale:
    """Distance to the CTC surface, 0 … ``cap_mm`` (clipped), bright = on the wall.

    Attributes:
        cap_mm: the end of the scale; farther points take its colour.
        cmap: a perceptual colormap of :data:`viewer.colors.COLORMAPS`.
    """

    cap_mm: float = RESIDUAL_CAP_MM
    cmap: str = "viridis"

    def __post_init__(self):
        if not (np.isfinite(self.cap_mm) and self.cap_mm > 0):
            raise ValueError(f"the residual cap must be > 0 mm, got {self.cap_mm}")

    @property
    def _scale(self) -> ColorScale:
        return ColorScale(0.0, self.cap_mm, cmap=self.cmap, low_is_bright=True)

    def rgb(self, distance_mm: np.ndarray) -> np.ndarray:
        """(M,) mm → (M, 3) uint8; NaN → grey."""
        return self._scale.rgb(distance_mm)

    def legend(self, distance_mm: np.ndarray | None = None) -> str:
        """One line for the panel; with the distances, their median and the share beyond the cap."""
        text = (f"OC point → CTC surface distance, 0–{self.cap_mm:g} mm ({self.cmap}, bright = on "
                f"the wall; ≥ {self.cap_mm:g} mm, the matcher's cap, all darkest)")
        if distance_mm is not None and len(distance_mm):
            d = np.asarray(distance_mm, float)
            text += (f"; median {np.nanmedian(d):.2f} mm, {100 * np.mean(d >= self.cap_mm):.0f}% "
                     f"of {len(d)} points at or beyond the cap")
        return text

    def legend_html(self) -> str:
        ticks = [(v, f"{v:g}") for v in np.linspace(0, self.cap_mm, 5)]
        return _bar_html(self.rgb, np.linspace(0, self.cap_mm, 16), ticks, 0.0, self.cap_mm,
                         f"distance to the CTC surface (mm); bright = on the wall, "
                         f"≥ {self.cap_mm:g} mm clipped")


def sigma_difference(sigma_a: np.ndarray, sigma_b: np.ndarray) -> np.ndarray:
    """(P,) ``log(σ_a / σ_b)`` per patch: < 0 where method a fits better (lower σ), 0 where
    they agree; NaN where either σ is missing, infinite or not > 0."""
    a, b = np.asarray(sigma_a, np.float64), np.asarray(sigma_b, np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"expected two (P,) σ of the same patches, got {a.shape} and {b.shape}")
    ok = np.isfinite(a) & np.isfinite(b) & (a > 0) & (b > 0)
    out = np.full(a.shape, np.nan)
    out[ok] = np.log(a[ok] / b[ok])
    return out


# An odd table: its middle entry is exactly 0, and mirrored values take mirrored entries
# (round-half-even of 254·t and 254·(1 - t) always sums to 254).
_N_DIVERGING = 255


@dataclasses.dataclass(frozen=True)
class DivergingScale:
    """``log(σ_a / σ_b)`` in ``[-limit, +limit]`` (symmetric, clipped) → a diverging colormap:
    blue where a has the lower σ, white where they agree, red where b has.

    Attributes:
        limit: the half-range in log units (``log 2`` ends the bar at a factor 2).
        cmap: a matplotlib diverging colormap.
        names: the two methods, for the legend.
    """

    limit: float
    cmap: str = "RdBu_r"
    names: tuple[str, str] = ("a", "b")

    def __post_init__(self):
        if not (np.isfinite(self.limit) and self.limit > 0):
            raise ValueError(f"a diverging scale needs a limit > 0, got {self.limit}")

    @property
    def vmin(self) -> float:
        return -self.limit

    @property
    def vmax(self) -> float:
        return self.limit

    def normalise(self, diff: np.ndarray) -> np.ndarray:
        """log ratio → [0, 1], 0.5 at equal σ; NaN stays NaN."""
        return np.clip(0.5 + 0.5 * np.asarray(diff, np.float64) / self.limit, 0.0, 1.0)

    def rgb(self, diff: np.ndarray) -> np.ndarray:
        """(P,) log ratios → (P, 3) uint8; NaN → grey (not the white of 'equal')."""
        t = self.normalise(diff)
        idx = np.rint(np.nan_to_num(t, nan=0.5) * (_N_DIVERGING - 1)).astype(np.int64)
        out = _diverging_lut(self.cmap)[idx]
        out[~np.isfinite(t)] = NAN_RGB
        return out

    def legend(self) -> str:
        a, b = self.names
        f = float(np.exp(self.limit))
        return (f"log(σ_{a} / σ_{b}), ±{self.limit:.3g} (σ ratio 1/{f:.3g} … {f:.3g}): blue = "
                f"{a} lower σ, white = equal, red = {b} lower σ; grey = no σ")

    def legend_html(self) -> str:
        a, b = self.names
        vals = np.linspace(-self.limit, self.limit, 5)
        ticks = [(v, f"×{np.exp(v):.3g}") for v in vals]
        return _bar_html(self.rgb, np.linspace(-self.limit, self.limit, 17), ticks, -self.limit,
                         self.limit, f"σ_{a} / σ_{b} (log scale); blue = {a} lower, "
                                     f"red = {b} lower")


def difference_scale(diff: np.ndarray, *, percentile: float = 95.0,
                     min_limit: float = float(np.log(1.05)),
                     names: tuple[str, str] = ("a", "b")) -> DivergingScale:
    """A symmetric scale for ``diff`` (:func:`sigma_difference`): the ``percentile``-th
    |log ratio|, at least ``min_limit`` (5 %), so one outlier patch does not wash out the rest."""
    d = np.abs(np.asarray(diff, np.float64))
    d = d[np.isfinite(d)]
    limit = float(np.percentile(d, percentile)) if len(d) else min_limit
    return DivergingScale(max(limit, min_limit), names=names)


_LUTS: dict[str, np.ndarray] = {}


def _diverging_lut(name: str) -> np.ndarray:
    if name not in _LUTS:
        import matplotlib

        try:
            cmap = matplotlib.colormaps[name]
        except KeyError:
            raise ValueError(f"unknown colormap {name!r} (a matplotlib name such as RdBu_r, "
                             "coolwarm, PuOr)") from None
        _LUTS[name] = (cmap(np.linspace(0, 1, _N_DIVERGING))[:, :3] * 255).round().astype(np.uint8)
    return _LUTS[name]

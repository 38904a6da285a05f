"""σ per mesh vertex, interpolated from the patch scores, and its perceptual colour scale.

Each vertex takes an inverse-distance weighted mean of the σ of its ``k`` nearest patch
centres (Shepard weights ``1 / d**power``), so the colour is continuous over the wall and
equals a patch's σ at its centre. Low σ is a good match: by default the colormap runs from
dark (high σ) to bright (low σ), so the match glows.
"""

from __future__ import annotations

import dataclasses
import html
from typing import Literal

import numpy as np

# The interpolation lives in colonmatch (the score folder's VTK model paints σ the same way);
# re-exported here under its old names.
from colonmatch.scoring.vertex_sigma import Interpolation, patch_interpolation  # noqa: F401

Colormap = Literal["viridis", "magma", "cividis", "plasma", "inferno"]
COLORMAPS: tuple[str, ...] = ("viridis", "magma", "cividis", "plasma", "inferno")
NAN_RGB = (150, 150, 150)


@dataclasses.dataclass(frozen=True)
class ColorScale:
    """Maps σ in ``[vmin, vmax]`` (linearly or in log) to a perceptual colormap.

    Attributes:
        vmin, vmax: the σ range, mm; values outside are clipped.
        log: map log σ instead of σ (needs vmin > 0).
        cmap: a matplotlib perceptual colormap name.
        low_is_bright: put low σ (good matches) at the bright end.
    """

    vmin: float
    vmax: float
    log: bool = False
    cmap: str = "viridis"
    low_is_bright: bool = True

    def __post_init__(self):
        if self.cmap not in COLORMAPS:
            raise ValueError(f"unknown colormap {self.cmap!r}; valid: {', '.join(COLORMAPS)}")
        if not (np.isfinite(self.vmin) and np.isfinite(self.vmax)):
            raise ValueError(f"σ range must be finite, got {self.vmin}..{self.vmax}")
        if self.log and self.vmin <= 0:
            raise ValueError(f"a log scale needs vmin > 0, got {self.vmin}")

    def normalise(self, values: np.ndarray) -> np.ndarray:
        """σ → position in [0, 1] along the colormap (NaN stays NaN)."""
        v = np.asarray(values, np.float64)
        lo, hi = self.vmin, max(self.vmax, self.vmin * (1 + 1e-9) + 1e-12)
        if self.log:
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (np.log(np.maximum(v, lo)) - np.log(lo)) / (np.log(hi) - np.log(lo))
        else:
            t = (v - lo) / (hi - lo)
        t = np.clip(t, 0.0, 1.0)
        return 1.0 - t if self.low_is_bright else t

    def rgb(self, values: np.ndarray) -> np.ndarray:
        """σ → (N, 3) uint8 colours; NaN → grey."""
        t = self.normalise(values)
        lut = colormap_lut(self.cmap)
        idx = np.round(np.nan_to_num(t) * 255).astype(np.int64)
        out = lut[idx]
        out[~np.isfinite(t)] = NAN_RGB
        return out

    def ticks(self, n: int = 5) -> list[float]:
        """n σ values spread evenly along the bar (geometrically when log)."""
        if self.log:
            return list(np.geomspace(self.vmin, self.vmax, n))
        return list(np.linspace(self.vmin, self.vmax, n))

    def legend_html(self, title: str = "σ (mm)") -> str:
        """A horizontal colour bar with tick labels, for ``gui.add_html``."""
        stops = ", ".join(f"rgb{tuple(int(c) for c in self.rgb(np.array([v]))[0])} {100 * i / 15:.0f}%"
                          for i, v in enumerate(self._bar_values(16)))
        ticks = "".join(f'<span>{_fmt(v)}</span>' for v in self.ticks())
        scale = "log" if self.log else "linear"
        return (f'<div style="font-size:0.8em;padding:0 0.5em">'
                f'<div>{html.escape(title)}, {scale}; bright = low σ = better match</div>'
                f'<div style="height:14px;border-radius:3px;background:linear-gradient(to right, {stops})">'
                f'</div><div style="display:flex;justify-content:space-between">{ticks}</div></div>')

    def _bar_values(self, n: int) -> np.ndarray:
        return np.geomspace(self.vmin, self.vmax, n) if self.log else np.linspace(self.vmin, self.vmax, n)


def default_range(sigma: np.ndarray, *, upper_percentile: float = 90.0) -> tuple[float, float]:
    """(σ_min, the ``upper_percentile``-th σ): the low end keeps its contrast."""
    s = np.asarray(sigma, np.float64)
    s = s[np.isfinite(s)]
    lo, hi = float(s.min()), float(np.percentile(s, upper_percentile))
    return lo, hi if hi > lo else lo * 1.01 + 1e-6


def colormap_lut(name: str) -> np.ndarray:
    """(256, 3) uint8 table of a matplotlib colormap."""
    return _LUTS.get(name) if name in _LUTS else _LUTS.setdefault(name, _make_lut(name))


_LUTS: dict[str, np.ndarray] = {}


def _make_lut(name: str) -> np.ndarray:
    import matplotlib

    return (matplotlib.colormaps[name](np.linspace(0, 1, 256))[:, :3] * 255).round().astype(np.uint8)


def _fmt(v: float) -> str:
    return f"{v:.3g}"

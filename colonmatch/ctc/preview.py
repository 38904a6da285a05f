"""preview.png: the colon wall with its patch centres, seen along its two widest axes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

COLOURS = {"wall": "#4c78a8", "fold": "#f58518", "polyp": "#e45756"}


def write_preview(path: str | Path, vertices_mm: np.ndarray, centers_mm: np.ndarray, labels: np.ndarray,
                  *, title: str = "") -> None:
    """Two projections (principal axes 1-2 and 1-3) of the (V, 3) wall and (P, 3) centres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mean = vertices_mm.mean(0)
    _, _, axes = np.linalg.svd(vertices_mm[:: max(len(vertices_mm) // 20000, 1)] - mean, full_matrices=False)
    wall = (vertices_mm[:: max(len(vertices_mm) // 30000, 1)] - mean) @ axes.T
    cen = (centers_mm - mean) @ axes.T
    fig, panels = plt.subplots(2, 1, figsize=(10, 7), constrained_layout=True)
    for ax, (a, b) in zip(panels, ((0, 1), (0, 2)), strict=True):
        ax.scatter(wall[:, a], wall[:, b], s=0.2, c="0.8", linewidths=0)
        for name, colour in COLOURS.items():
            sel = labels == name
            ax.scatter(cen[sel, a], cen[sel, b], s=60 if name == "polyp" else 6, c=colour,
                       label=f"{name} ({np.count_nonzero(sel)})", edgecolors="k" if name == "polyp" else "none")
        ax.set_aspect("equal")
        ax.set_xlabel(f"principal axis {a + 1} (mm)")
        ax.set_ylabel(f"principal axis {b + 1} (mm)")
    panels[0].legend(loc="upper right", fontsize=8)
    panels[0].set_title(title)
    fig.savefig(path, dpi=100)
    plt.close(fig)

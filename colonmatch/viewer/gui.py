"""The GUI's panels: heatmap controls, the selected patch, the ranked list, Fig. 6, Table 1, export.

``ControlPanel`` builds the handles and shows what the app passes in; it changes no state
of its own. The app subscribes to the handles (``viewer.app``); what the panels say is
made by the plain functions of ``viewer.panels``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from colonmatch.viewer.colors import COLORMAPS, ColorScale
from colonmatch.viewer.data import MethodScores, ResultData
from colonmatch.viewer.panels import (
    plain_markdown,
    polyp_table_markdown,
    ranked_label,
    selection_markdown,
    sigma_figure,
)
from colonmatch.viewer.settings import ViewSettings


class ControlPanel:
    """The handles of the GUI, grouped in folders; all browser tabs share them (viser broadcasts).

    Args:
        gui: the server's ``gui`` API.
        data: the loaded result.
        settings: the viewer's knobs (rows of the ranked list).
        m: the method shown first.
        k: the patch selected first.
        scale: the colour scale shown first.
        extra_panels: called with ``gui`` after the "Selected patch" folder, to add the
            panels that check the selected match (``viewer.inspect_panels``) beside it.
    """

    def __init__(self, gui, data: ResultData, settings: ViewSettings, m: MethodScores, k: int,
                 scale: ColorScale, *, extra_panels: Callable | None = None):
        self.data = data
        self._syncing = False
        gui.configure_theme(control_width="large")
        gui.add_markdown(f"**colonmatch** · {plain_markdown(data.root.name)} · {len(data.centers_mm)} patches, "
                         f"{len(data.vertices):,} vertices")
        with gui.add_folder("Heatmap"):
            self.method = gui.add_dropdown("Method", data.method_names, initial_value=m.name)
            self.cmap = gui.add_dropdown("Colormap", COLORMAPS, initial_value=scale.cmap)
            self.log = gui.add_checkbox("Log σ", initial_value=False)
            self.range = gui.add_multi_slider("σ range (mm)", *slider_limits(m.sigma),
                                              initial_value=(scale.vmin, scale.vmax))
            self.compare = gui.add_dropdown("Compare with", ("none", *data.method_names),
                                            initial_value="none",
                                            hint="Colour by log(σ of this method / σ of that one)")
            self.legend = gui.add_html(scale.legend_html(_legend_title(m)))
        with gui.add_folder("Selected patch"):
            self.info = gui.add_markdown(selection_markdown(data, m, k))
            self.fly = gui.add_button("Fly to (view from the lumen)")
            self.show_cloud = gui.add_checkbox("OC cloud on this patch", initial_value=True,
                                               disabled=data.cloud_oc is None)
            self.show_cameras = gui.add_checkbox("OC cameras on the match (Fig. 5)", initial_value=True,
                                                 disabled=data.camera is None)
            self.show_markers = gui.add_checkbox("Patch markers", initial_value=True)
            self.residual_colours = gui.add_checkbox(
                "Colour the OC cloud by its distance to the wall", initial_value=False,
                disabled=data.cloud_oc is None)
        if extra_panels is not None:
            extra_panels(gui)
        with gui.add_folder("Ranked list"):
            self.rows = [gui.add_button(f"#{i + 1}") for i in range(min(settings.top_k, len(data.centers_mm)))]
        with gui.add_folder("σ over all patches (Fig. 6)"):
            self.chart = gui.add_plotly(sigma_figure(data, m, k, log=scale.log), aspect=1.2)
        with gui.add_folder("Polyps (Table 1)"):
            self.table = gui.add_markdown(polyp_table_markdown(data, m))
        with gui.add_folder("Export"):
            self.download = gui.add_button("Download scores.csv")
            self.export = gui.add_button("Export scene as HTML")
            self.export_png = gui.add_button("Download the 3-D view (PNG)")
        if data.notes:
            with gui.add_folder("Notes", expand_by_default=False):
                gui.add_markdown("\n".join(f"- {plain_markdown(n)}" for n in data.notes))

    def on_change(self, handle, fn: Callable[[], object]) -> None:
        """Call ``fn()`` when the user changes ``handle``, not when ``sync`` does."""
        handle.on_update(lambda _: None if self._syncing else fn())

    def sync(self, m: MethodScores, scale: ColorScale) -> None:
        """Show the method and scale in the controls without their handlers firing back."""
        self._syncing = True
        try:
            self.method.value = m.name
            lo, hi, step = slider_limits(m.sigma)
            self.range.min, self.range.max, self.range.step = lo, hi, step
            self.range.value = (float(np.clip(scale.vmin, lo, hi)), float(np.clip(scale.vmax, lo, hi)))
            self.log.value = scale.log
        finally:
            self._syncing = False

    def show_legend(self, m: MethodScores, scale: ColorScale) -> None:
        self.legend.content = scale.legend_html(_legend_title(m))

    def show_selection(self, m: MethodScores, k: int) -> None:
        self.info.content = selection_markdown(self.data, m, k)

    def show_ranked(self, m: MethodScores) -> None:
        for row, k in zip(self.rows, m.top(len(self.rows)), strict=False):
            row.label = ranked_label(self.data, m, int(k))

    def show_chart(self, m: MethodScores, k: int, *, log: bool) -> None:
        self.chart.figure = sigma_figure(self.data, m, k, log=log)

    def show_table(self, m: MethodScores) -> None:
        self.table.content = polyp_table_markdown(self.data, m)


def slider_limits(sigma: np.ndarray) -> tuple[float, float, float]:
    """(min, max, step) of the σ range slider: from 0 to the largest σ, in ~500 steps."""
    hi = float(np.nanmax(sigma))
    step = float(10 ** np.floor(np.log10(max(hi, 1e-9) / 500)))
    return 0.0, float(np.ceil(hi / step) * step), step


def _legend_title(m: MethodScores) -> str:
    return f"σ of {m.name} (mm)"

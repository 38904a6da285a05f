"""The viser app: the σ heatmap over the CTC colon, patch inspection and the paper's figures.

``serve(result_dir)`` loads a result folder (``viewer.data``) and builds a ``ViewerApp``: it
holds the state (method, colour scale, selected patch) and wires the parts, ``viewer.scene``
(heatmap, markers, OC cloud), ``viewer.cameras`` (OC frustums and frames), ``viewer.gui``
(the panels) and ``viewer.picking`` (clicks on the wall). All browser tabs share one scene
and one GUI state (viser broadcasts both); "fly to" moves only the camera of the tab that asked.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from colonmatch.ctc.mesh import ColonMesh
from colonmatch.viewer.access import (
    AccessPolicy,
    check_host,
    guarded_server,
    page_url,
    wait_until_interrupted,
)
from colonmatch.viewer.batch import BatchBrowser, is_batch_dir, load_batch
from colonmatch.viewer.cameras import OcCameras
from colonmatch.viewer.colors import ColorScale, default_range, patch_interpolation
from colonmatch.viewer.data import MethodScores, ResultData, load_result
from colonmatch.viewer.geometry import fly_to_pose
from colonmatch.viewer.gui import ControlPanel
from colonmatch.viewer.picking import MeshPicker
from colonmatch.viewer.scene import ColonScene
from colonmatch.viewer.settings import ViewSettings


class ViewerApp:
    """One viser server showing one result folder.

    Attributes:
        data: the loaded result.
        server: the ``viser.ViserServer``.
        method: the method whose σ colours the colon.
        scale: the colour scale of the heatmap.
        selected: the inspected patch index.
        scene, cameras, gui, picker: the parts (``viewer.scene``, ``.cameras``, ``.gui``, ``.picking``).
        colon: the colon mesh and its one ray-casting scene (picking, residuals, endoscopy).
        open_time_s: seconds from ``serve`` being called to the scene and panels being ready.
        token: the secret the WebSocket URL must carry (``viewer.access``), or None.
    """

    def __init__(self, data: ResultData, server, *, settings: ViewSettings = ViewSettings(),
                 token: str | None = None):
        self.data, self.server, self.settings, self.token = data, server, settings, token
        self._lock = threading.RLock()
        self.interp = patch_interpolation(data.vertices, data.centers_mm, k=settings.neighbours,
                                          power=settings.power)
        first = data.method("cpd") if "cpd" in data.method_names else data.methods[0]
        self.method, self.selected = first.name, first.best
        self.scale = ColorScale(*default_range(first.sigma), cmap=settings.cmap)
        self.open_time_s = float("nan")
        self.scene = ColonScene(server, data, settings, facing_patch=first.best,
                                on_marker_click=lambda ev: self._on_marker_click(ev),
                                on_mesh_click=lambda ev: self._on_mesh_click(ev))
        self.cameras = OcCameras(server, data, settings, lock=self._lock)
        # One ray-casting scene over the colon (built on its first query) for picking, the
        # residuals and the virtual endoscopy.
        self.colon = ColonMesh(data.vertices, data.faces, data.vertex_normals)
        self.picker = MeshPicker(self.colon, data.centers_mm)
        self.scope = self.ct = None
        self.panel_notes: list[str] = []    # why a checking panel is missing (shown in Notes)
        self.gui = ControlPanel(server.gui, data, settings, first, self.selected, self.scale,
                                extra_panels=self._add_inspect_panels)
        self._subscribe()
        # The handles tests/test_viewer_logic.py drives, under the names they had before the split.
        g = self.gui
        self._method, self._cmap, self._log, self._range = g.method, g.cmap, g.log, g.range
        self._info, self._rows, self._chart, self._table = g.info, g.rows, g.chart, g.table
        self._frustums, self._frames_drawn = self.cameras.handles, self.cameras.frames_drawn
        self.refresh()
        # The reviewer's verdict on the answer, saved to review.json (viewer.review).
        from colonmatch.viewer.review import ReviewPanel, review_summary

        root = data.folder.root
        self.review = ReviewPanel(server.gui, root, review_summary(root, data.summary),
                                  method=self.method)

    # ----- public API (what the GUI handlers call; tests drive them too) -----

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        """The address to open (with the token, when there is one)."""
        return page_url(self.server.get_host(), self.port, self.token)

    @property
    def scores(self) -> MethodScores:
        return self.data.method(self.method)

    def vertex_colors(self) -> np.ndarray:
        """(V, 3) uint8 colours of the colon for the current method and scale."""
        return self.scale.rgb(self.interp(self.scores.sigma))

    def set_method(self, name: str) -> None:
        """Colour by ``name``, reset the σ range to its default and select its best match."""
        m = self.data.method(name)
        with self._lock:
            self.method = name
            vmin, vmax = default_range(m.sigma)
            self.scale = dataclasses.replace(self.scale, vmin=vmin, vmax=vmax, log=self.scale.log)
            self.selected = m.best
            self.gui.sync(m, self.scale)
            self.refresh()

    def set_scale(self, *, vmin: float | None = None, vmax: float | None = None,
                  log: bool | None = None, cmap: str | None = None) -> None:
        """Change the colour scale and recolour the colon."""
        with self._lock:
            s = self.scale
            lo = s.vmin if vmin is None else float(vmin)
            hi = s.vmax if vmax is None else float(vmax)
            use_log = s.log if log is None else bool(log)
            if use_log:
                lo = max(lo, float(np.nanmin(self.scores.sigma)) * 0.5, 1e-6)
            self.scale = ColorScale(lo, max(hi, lo * (1 + 1e-6) + 1e-9), log=use_log,
                                    cmap=s.cmap if cmap is None else cmap)
            self._update_heatmap()
            if use_log != s.log:
                self._update_chart()

    def select(self, patch_id: int) -> None:
        """Inspect patch ``patch_id``: its σ, rank, σ/σ_min, and the OC cloud registered onto it."""
        patch_id = int(patch_id)
        if not 0 <= patch_id < len(self.data.centers_mm):
            raise ValueError(f"patch {patch_id} outside 0..{len(self.data.centers_mm) - 1}")
        with self._lock:
            self.selected = patch_id
            self._update_selection()
            self._update_chart()

    def fly_to(self, client, patch_id: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Put ``client``'s camera inside the lumen, looking at the patch (a colonoscope's view).

        Returns:
            (position, look_at) in CT mm.
        """
        k = self.selected if patch_id is None else int(patch_id)
        pos, target, up = fly_to_pose(self.data.centers_mm[k], self.data.normals[k],
                                      self.settings.fly_distance_mm)
        with client.atomic():
            client.camera.up_direction = up
            client.camera.position = pos
            client.camera.look_at = target
        return pos, target

    def fly_to_scope(self, client) -> None:
        """Put ``client``'s camera where the registration puts the scope for the chosen frame."""
        if self.scope is not None:
            self.scope.fly_to(client)

    def export_html(self) -> str:
        """A standalone HTML page of the current scene (no server needed to open it)."""
        return self.server.get_scene_serializer().as_html()   # serialize() unregisters it

    def stop_threads(self) -> None:
        """Stop this view's own threads (frame decoding, flicker), not the server."""
        self.cameras.stop()
        if self.scope is not None:
            self.scope.stop()

    def stop(self) -> None:
        self.stop_threads()
        self.server.stop()

    def wait(self) -> None:
        """Serve until interrupted (Ctrl-C), then stop the server."""
        wait_until_interrupted(self.stop)

    def refresh(self) -> None:
        """Redraw everything that depends on the method, scale and selection."""
        with self._lock:
            m = self.scores
            self._update_heatmap()
            self.scene.show_best(m)
            self._update_frustums()
            self._update_selection()
            self.gui.show_ranked(m)
            self._update_chart()
            self.gui.show_table(m)

    # ----- wiring -----

    def _subscribe(self) -> None:
        """Connect the GUI's handles to the app (setting a handle's value fires them too)."""
        g, d = self.gui, self.data
        g.on_change(g.method, lambda: self.set_method(g.method.value))
        g.on_change(g.cmap, lambda: self.set_scale(cmap=g.cmap.value))
        g.on_change(g.log, lambda: self.set_scale(log=g.log.value))
        g.on_change(g.range, lambda: self.set_scale(vmin=g.range.value[0], vmax=g.range.value[1]))
        g.on_change(g.show_cloud, self._update_selection)
        g.on_change(g.show_cameras, self._update_frustums)
        g.on_change(g.show_markers, lambda: self.scene.show_markers(g.show_markers.value))
        g.fly.on_click(lambda ev: ev.client is not None and self.fly_to(ev.client))
        for i, row in enumerate(g.rows):
            row.on_click(lambda _ev, i=i: self.select(int(self.scores.top(len(g.rows))[i])))
        g.download.on_click(lambda ev: ev.client is not None and ev.client.send_file_download(
            "scores.csv", d.scores_csv.read_bytes(), save_immediately=True))
        g.export.on_click(lambda ev: ev.client is not None and ev.client.send_file_download(
            "colonmatch_scene.html", self.export_html().encode(), save_immediately=True))
        g.export_png.on_click(lambda ev: ev.client is not None and self._send_view_png(ev.client))
        g.on_change(g.compare, self._update_heatmap)
        g.on_change(g.residual_colours, self._update_selection)
        if self.scope is not None:
            s = self.scope
            for h in (s.frame, s.sigma_colours):
                g.on_change(h, self._update_scope)
            for h in (s.mode, s.alpha):
                g.on_change(h, s.show)
            s.fly.on_click(lambda ev: ev.client is not None and self.fly_to_scope(ev.client))
            s.download.on_click(lambda ev: ev.client is not None and self._send_scope_png(ev.client))
        if self.ct is not None:
            g.on_change(self.ct.window, self._update_ct)

    def _update_heatmap(self) -> None:
        other = self.gui.compare.value
        if other == "none" or other == self.method:
            self.scene.show_heatmap(self.vertex_colors())
            self.gui.show_legend(self.scores, self.scale)
            return
        from colonmatch.viewer.residuals import difference_scale, sigma_difference

        diff = sigma_difference(self.scores.sigma, self.data.method(other).sigma)
        scale = difference_scale(diff, names=(self.method, other))
        self.scene.show_heatmap(scale.rgb(self.interp(diff)))
        self.gui.legend.content = scale.legend_html()

    def _update_selection(self) -> None:
        m, k = self.scores, self.selected
        colour_by = None
        if self.gui.residual_colours.value:
            from colonmatch.viewer.residuals import ResidualScale

            colour_by = lambda p: ResidualScale().rgb(self.colon.distance(p))  # noqa: E731
        self.scene.show_selection(k, m.T_ct_oc[k] if m.T_ct_oc is not None else None,
                                  show_cloud=self.gui.show_cloud.value, colour_by=colour_by)
        self.gui.show_selection(m, k)
        self._update_scope()
        self._update_ct()

    # ----- the panels that check the selected match against the CT -----

    def _add_inspect_panels(self, gui) -> None:
        """The scope-vs-CT and CT-slice folders, when the result has what they need."""
        from colonmatch.errors import InputError
        from colonmatch.viewer.endoscopy import VirtualEndoscope
        from colonmatch.viewer.inspect_panels import CTPanel, ScopePanel
        from colonmatch.viewer.slices import WINDOWS, CTSlices, read_result_ct
        from colonmatch.viewer.sweep import FrameReader, load_sweep

        d = self.data
        try:
            sweep = load_sweep(d)
        except InputError as exc:
            self.panel_notes.append(f"no scope-vs-CT view: {exc.problem}")
        else:
            self.panel_notes.extend(sweep.notes)
            frames = FrameReader(sweep) if sweep.source is not None else None
            self.scope = ScopePanel(gui, sweep, VirtualEndoscope(self.colon), frames)
        notes: list[str] = []
        ct = read_result_ct(d, notes=notes)
        self.panel_notes.extend(notes)
        if ct is not None:
            self.ct = CTPanel(gui, CTSlices(ct), tuple(WINDOWS))
        if self.panel_notes:
            from colonmatch.viewer.panels import plain_markdown

            with gui.add_folder("Not shown", expand_by_default=False):
                gui.add_markdown("\n".join(f"- {plain_markdown(n)}" for n in self.panel_notes))

    def _update_scope(self) -> None:
        if self.scope is None:
            return
        m, k = self.scores, self.selected
        # The σ colours only when asked: interpolating them is not free on a 200k-vertex colon.
        rgb = self.vertex_colors() if self.scope.sigma_colours.value else None
        self.scope.update(m.T_ct_oc[k] if m.T_ct_oc is not None else None, rgb)

    def _update_ct(self) -> None:
        if self.ct is None:
            return
        m, k, d = self.scores, self.selected, self.data
        points = colours = None
        if d.cloud_oc is not None and m.T_ct_oc is not None:
            from colonmatch.transforms import apply_T
            from colonmatch.viewer.residuals import ResidualScale

            points = apply_T(m.T_ct_oc[k], d.cloud_oc)
            colours = ResidualScale().rgb(self.colon.distance(points))
        self.ct.update(d.centers_mm[k], patch_points_mm=d.patches.points(k),
                       oc_points_mm=points, oc_colors=colours)

    def _send_scope_png(self, client) -> None:
        png = self.scope.side_by_side_png() if self.scope is not None else None
        if png is not None:
            client.send_file_download(f"scope_ct_patch{self.selected}_frame"
                                      f"{int(self.scope.frame.value)}.png", png,
                                      save_immediately=True)

    def _send_view_png(self, client) -> None:
        from colonmatch.viewer.inspect_panels import png_bytes

        img = client.get_render(height=720, width=1280, transport_format="png")
        client.send_file_download("colonmatch_view.png", png_bytes(np.asarray(img)[..., :3]),
                                  save_immediately=True)

    def _update_frustums(self) -> None:
        """The OC cameras through the winning transform (Fig. 5), if there is one and they are on."""
        m = self.scores
        on = m.T_ct_oc is not None and self.gui.show_cameras.value
        self.cameras.draw(m.T_ct_oc[m.best] if on else None)

    def _update_chart(self) -> None:
        self.gui.show_chart(self.scores, self.selected, log=self.scale.log)

    def _on_marker_click(self, event) -> None:
        if event.instance_index is not None:
            self.select(int(event.instance_index))

    def _on_mesh_click(self, event) -> None:
        k = self.picker.patch(np.asarray(event.ray_origin), np.asarray(event.ray_direction))
        if k is not None:
            self.select(k)


def serve(result_dir: str | Path, *, host: str = "127.0.0.1", port: int = 8080, block: bool = True,
          settings: ViewSettings = ViewSettings(), allow_origins: Sequence[str] = (),
          token: str | None = None) -> ViewerApp | BatchBrowser:
    """Load ``result_dir`` and serve the viewer; a batch folder is served as a ``BatchBrowser``.

    Only pages from the viewer's own address (and ``allow_origins``) may open its WebSocket,
    and with a ``token`` only a WebSocket URL that carries it (``viewer.access``).

    Args:
        result_dir: a result folder (ctc/, score/, recon/) or its score folder; or a batch
            folder (``results.csv``, ``cases/``: ``viewer.batch``), its cases one at a time.
        host: interface to listen on; 127.0.0.1 keeps it on this machine.
        port: TCP port; 0 picks a free one; a taken port moves to the next free one.
        block: serve until interrupted (Ctrl-C), then stop.
        allow_origins: further page origins (``scheme://host:port``) allowed to connect.
        token: a secret the WebSocket URL must carry (``viewer.access.new_token()``); ``url``
            then includes it.
    Raises:
        InputError: a missing or corrupt file, a host this machine cannot listen on, or a bad
            origin, named, before any server starts.
    """
    t0 = time.perf_counter()
    check_host(host, source="host")
    policy = AccessPolicy.make(host, allow_origins, token)
    # Everything is read and checked before a server starts.
    batch = load_batch(result_dir) if is_batch_dir(result_dir) else None
    data = None if batch is not None else load_result(result_dir)
    server = guarded_server(policy, host=host, port=port if port else _free_port(host), verbose=False)
    try:
        if batch is not None:
            shown = BatchBrowser(server, batch, lambda d: ViewerApp(
                load_result(d), server, settings=settings, token=token), token=token)
        else:
            shown = ViewerApp(data, server, settings=settings, token=token)
    except Exception:
        server.stop()
        raise
    shown.open_time_s = time.perf_counter() - t0
    if block:
        shown.wait()
    return shown


def _free_port(host: str) -> int:
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]

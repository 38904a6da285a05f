"""The viser app: the σ heatmap over the CTC colon, patch inspection and the paper's figures.

``serve(result_dir)`` loads a result folder (``viewer.data``) and builds a ``ViewerApp``: it
holds the state (method, colour scale, selected patch) and wires the parts, ``viewer.scene``
(heatmap, markers, OC cloud), ``viewer.cameras`` (OC frustums and frames), ``viewer.gui``
(the panels) and ``viewer.picking`` (clicks on the wall). All browser tabs share one scene
and one GUI state (viser broadcasts both); "fly to" moves only the camera of the tab that asked.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from viewer.access import AccessPolicy, guarded_server, page_url
from viewer.cameras import OcCameras
from viewer.colors import ColorScale, default_range, patch_interpolation
from viewer.data import MethodScores, ResultData, load_result
from viewer.geometry import fly_to_pose
from viewer.gui import ControlPanel
from viewer.picking import MeshPicker
from viewer.scene import ColonScene
from viewer.settings import ViewSettings


class ViewerApp:
    """One viser server showing one result folder.

    Attributes:
        data: the loaded result.
        server: the ``viser.ViserServer``.
        method: the method whose σ colours the colon.
        scale: the colour scale of the heatmap.
        selected: the inspected patch index.
        scene, cameras, gui, picker: the parts (``viewer.scene``, ``.cameras``, ``.gui``, ``.picking``).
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
        self.picker = MeshPicker(data.vertices, data.faces, data.centers_mm)
        self.gui = ControlPanel(server.gui, data, settings, first, self.selected, self.scale)
        self._subscribe()
        # The handles tests/test_viewer_logic.py drives, under the names they had before the split.
        g = self.gui
        self._method, self._cmap, self._log, self._range = g.method, g.cmap, g.log, g.range
        self._info, self._rows, self._chart, self._table = g.info, g.rows, g.chart, g.table
        self._frustums, self._frames_drawn = self.cameras.handles, self.cameras.frames_drawn
        self.refresh()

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

    def export_html(self) -> str:
        """A standalone HTML page of the current scene (no server needed to open it)."""
        return self.server.get_scene_serializer().as_html()   # serialize() unregisters it

    def stop(self) -> None:
        self.cameras.stop()
        self.server.stop()

    def wait(self) -> None:
        """Serve until interrupted (Ctrl-C), then stop the server."""
        try:
            with contextlib.suppress(KeyboardInterrupt):
                while True:
                    time.sleep(1.0)
        finally:
            self.stop()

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

    def _update_heatmap(self) -> None:
        self.scene.show_heatmap(self.vertex_colors())
        self.gui.show_legend(self.scores, self.scale)

    def _update_selection(self) -> None:
        m, k = self.scores, self.selected
        self.scene.show_selection(k, m.T_ct_oc[k] if m.T_ct_oc is not None else None,
                                  show_cloud=self.gui.show_cloud.value)
        self.gui.show_selection(m, k)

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
          token: str | None = None) -> ViewerApp:
    """Load ``result_dir`` and serve the viewer.

    Only pages from the viewer's own address (and ``allow_origins``) may open its WebSocket,
    and with a ``token`` only a WebSocket URL that carries it (``viewer.access``).

    Args:
        result_dir: a result folder (ctc/, score/, recon/) or its score folder.
        host: interface to listen on; 127.0.0.1 keeps it on this machine.
        port: TCP port; 0 picks a free one; a taken port moves to the next free one.
        block: serve until interrupted (Ctrl-C), then stop.
        allow_origins: further page origins (``scheme://host:port``) allowed to connect.
        token: a secret the WebSocket URL must carry (``viewer.access.new_token()``); ``url``
            then includes it.
    Raises:
        InputError: a missing or corrupt file, or a bad origin, named, before any server starts.
    """
    t0 = time.perf_counter()
    policy = AccessPolicy.make(host, allow_origins, token)
    data = load_result(result_dir)
    server = guarded_server(policy, host=host, port=port if port else _free_port(host), verbose=False)
    try:
        app = ViewerApp(data, server, settings=settings, token=token)
    except Exception:
        server.stop()
        raise
    app.open_time_s = time.perf_counter() - t0
    if block:
        app.wait()
    return app


def _free_port(host: str) -> int:
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]

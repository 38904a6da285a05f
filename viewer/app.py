"""The viser app: the σ heatmap over the CTC colon, patch inspection and the paper's figures.

``serve(result_dir)`` loads a result folder (``viewer.data``), colours the colon by σ of the
chosen method (``viewer.colors``), sends it as a double-sided GLB (``viewer.glb``) and builds
the panels. All browser tabs share one scene and one GUI state (viser broadcasts both);
"fly to" moves only the camera of the tab that asked.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np

from colonmatch.transforms import R_to_quat, apply_T
from viewer.colors import COLORMAPS, ColorScale, default_range, patch_interpolation
from viewer.data import MethodScores, ResultData, load_result
from viewer.geometry import (
    fly_to_pose,
    frustum_unit,
    icosphere,
    overview_camera,
    rotation_and_scale,
)
from viewer.glb import mesh_glb
from viewer.panels import polyp_table_markdown, ranked_label, selection_markdown, sigma_figure

_MARKER_RGB = {"polyp": (230, 40, 40), "fold": (120, 170, 255), "wall": (235, 235, 235)}
_BEST_RGB, _TRUE_RGB, _SELECTED_RGB, _CLOUD_RGB = (255, 190, 0), (40, 200, 80), (0, 220, 255), (255, 120, 60)


@dataclasses.dataclass(frozen=True)
class ViewSettings:
    """Tuning knobs of the viewer (lengths in CT mm).

    Attributes:
        neighbours: patch centres blended per vertex (inverse-distance weights).
        power: Shepard exponent of those weights.
        top_k: rows of the ranked list.
        fly_distance_mm: how far from the wall "fly to" puts the camera, along the patch normal.
        marker_radius_mm: radius of the patch-centre markers.
        frustum_depth_mm: drawn depth of the OC camera frustums.
        max_frustums: at most this many OC cameras are drawn (evenly sub-sampled).
        max_cloud_points: the OC cloud is sub-sampled to this many points for display.
        frame_width_px: frame images on the frustums are resized to this width.
        cmap: initial colormap.
    """

    neighbours: int = 4
    power: float = 2.0
    top_k: int = 10
    fly_distance_mm: float = 18.0
    marker_radius_mm: float = 1.2
    frustum_depth_mm: float = 3.0
    max_frustums: int = 12
    max_cloud_points: int = 60_000
    frame_width_px: int = 160
    cmap: str = "viridis"


class ViewerApp:
    """One viser server showing one result folder.

    Attributes:
        data: the loaded result.
        server: the ``viser.ViserServer``.
        method: the method whose σ colours the colon.
        selected: the inspected patch index.
        open_time_s: seconds from ``serve`` being called to the scene and panels being ready.
    """

    def __init__(self, data: ResultData, server, *, settings: ViewSettings = ViewSettings()):
        self.data, self.server, self.settings = data, server, settings
        self._lock = threading.RLock()
        self._syncing = False
        self._raycaster = None
        self._frustums: list = []
        self._frame_cache: dict[int, np.ndarray | None] = {}
        self._frames_thread: threading.Thread | None = None
        self._frames_ready = threading.Event()      # images decoded
        self._frames_drawn = threading.Event()      # ... and on the frustums
        self.interp = patch_interpolation(data.vertices, data.centers_mm, k=settings.neighbours,
                                          power=settings.power)
        first = self._default_method()
        self.method = first.name
        self.selected = first.best
        self.scale = ColorScale(*default_range(first.sigma), cmap=settings.cmap)
        self.open_time_s = float("nan")
        self._build_scene()
        self._build_gui()
        self.refresh()

    # ----- public API (what the GUI handlers call; tests drive them too) -----

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{self.port}"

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
            self.scale = dataclasses.replace(self.scale, vmin=default_range(m.sigma)[0],
                                             vmax=default_range(m.sigma)[1],
                                             log=self.scale.log)
            self.selected = m.best
            self._sync_gui()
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
        if self._frames_thread is not None:
            self._frames_thread.join(timeout=30)
        self.server.stop()

    def wait(self) -> None:
        """Serve until interrupted (Ctrl-C), then stop the server."""
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def refresh(self) -> None:
        """Redraw everything that depends on the method, scale and selection."""
        with self._lock:
            self._update_heatmap()
            self._update_markers()
            self._update_frustums()
            self._update_selection()
            self._update_ranked_list()
            self._update_chart()
            self._update_table()

    # ----- scene -----

    def _default_method(self) -> MethodScores:
        names = self.data.method_names
        return self.data.method("cpd") if "cpd" in names else self.data.methods[0]

    def _build_scene(self) -> None:
        d, scene = self.data, self.server.scene
        scene.set_up_direction("+z")
        # Neutral light: the default environment map tints the colormap blue, and shadows
        # from the default lights would darken the view from inside the lumen.
        scene.configure_environment_map(None)
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.add_light_ambient("/light/ambient", intensity=1.6)
        best = self.scores.best
        position, centre, extent = overview_camera(d.vertices, facing=-d.normals[best])
        cam = self.server.initial_camera
        cam.look_at, cam.position = centre, position
        cam.near, cam.far = max(extent * 1e-4, 0.05), extent * 20
        self._glb = None
        sphere_v, sphere_f = icosphere()
        self._markers = scene.add_batched_meshes_simple(
            "/patches", sphere_v * self.settings.marker_radius_mm, sphere_f,
            batched_wxyzs=np.tile([1.0, 0, 0, 0], (len(d.centers_mm), 1)),
            batched_positions=d.centers_mm.astype(np.float32),
            batched_scales=np.where(d.labels == "polyp", 2.0, 1.0).astype(np.float32),
            batched_colors=np.array([_MARKER_RGB.get(lab, _MARKER_RGB["wall"]) for lab in d.labels], np.uint8),
            lod="off")
        self._markers.on_click(lambda ev: self._on_marker_click(ev))
        r = self.settings.marker_radius_mm
        self._best = scene.add_icosphere("/best", radius=2.5 * r, color=_BEST_RGB, opacity=0.6)
        self._best_label = scene.add_label("/best/label", "best match", anchor="bottom-left")
        self._sel = scene.add_icosphere("/selected", radius=2.2 * r, color=_SELECTED_RGB, wireframe=True)
        for k in np.flatnonzero(d.polyp_ids >= 0):
            pid = int(d.polyp_ids[k])
            text = f"polyp {pid}"
            if pid in d.polyp_diameters:
                text += f" ({d.polyp_diameters[pid]:g} mm)"
            if pid == d.target_polyp_id:
                text += " = true match"
                scene.add_icosphere(f"/polyps/{pid}/true", radius=4.5 * r, color=_TRUE_RGB,
                                    wireframe=True, position=d.centers_mm[k])
            scene.add_label(f"/polyps/{pid}/label", text, anchor="top-right",
                            position=d.centers_mm[k] + d.normals[k] * 2 * r)

    def _update_heatmap(self) -> None:
        d = self.data
        glb = mesh_glb(d.vertices, d.faces, self.vertex_colors(), normals=d.vertex_normals)
        self._glb = self.server.scene.add_glb("/colon", glb)
        self._glb.on_click(lambda ev: self._on_mesh_click(ev))
        if hasattr(self, "_legend"):
            self._legend.content = self.scale.legend_html(f"σ of {self.method} (mm)")

    def _update_markers(self) -> None:
        m, d = self.scores, self.data
        best = m.best
        self._best.position = d.centers_mm[best] + d.normals[best] * self.settings.marker_radius_mm
        self._best_label.text = f"best match ({self.method}): patch {best}, σ {m.sigma[best]:.3g} mm"

    def _update_selection(self) -> None:
        d, m, k = self.data, self.scores, self.selected
        self._sel.position = d.centers_mm[k]
        if hasattr(self, "_info"):
            self._info.content = selection_markdown(self.data, self.scores, self.selected)
        T = m.T_ct_oc[k] if m.T_ct_oc is not None else None
        if T is None:
            return
        if d.cloud_oc is not None and self._show_cloud.value:
            pts = _subsample(d.cloud_oc, self.settings.max_cloud_points)
            col = _subsample(d.cloud_colors, self.settings.max_cloud_points) if d.cloud_colors is not None \
                else np.array(_CLOUD_RGB, np.uint8)
            self.server.scene.add_point_cloud("/oc/cloud", apply_T(T, pts).astype(np.float32), col,
                                              point_size=0.15, precision="float32", point_shape="circle")
        else:
            self.server.scene.remove_by_name("/oc/cloud")

    def _update_frustums(self) -> None:
        """The OC sweep's cameras in CT space, through the winning transform (Fig. 5)."""
        cam, m = self.data.camera, self.scores
        for h in self._frustums:
            h.remove()
        self._frustums = []
        if cam is None or m.T_ct_oc is None or not self._show_cameras.value:
            return
        T_ct_oc = m.T_ct_oc[m.best]
        with_images = self._frames_loaded()
        R, s = rotation_and_scale(T_ct_oc[:3, :3])
        fov = cam.fov_y if cam.fov_y is not None else np.deg2rad(60)
        for j in self._frustum_indices():
            T = cam.T_oc_cam[j]
            q = R_to_quat(R @ rotation_and_scale(T[:3, :3])[0])
            self._frustums.append(self.server.scene.add_camera_frustum(
                f"/oc/cameras/{j:05d}", fov=float(fov), aspect=float(cam.aspect),
                scale=self.settings.frustum_depth_mm * frustum_unit(float(fov), float(cam.aspect)),
                thickness=0.05, color=(255, 255, 255),
                image=self._frame(j) if with_images else None, wxyz=(q[3], q[0], q[1], q[2]),
                position=s * R @ T[:3, 3] + T_ct_oc[:3, 3]))

    def _frames_loaded(self) -> bool:
        """True once the frame images are decoded; the first call starts decoding them.

        Decoding (a video pass, ~3 s for the phantom's 1920×540 sweep) runs in a thread so the
        viewer opens at once; the frustums are redrawn with their images when it is done.
        """
        cam = self.data.camera
        if not cam.frames and cam.video is None:
            return False
        if self._frames_thread is None:
            def load():
                for j in self._frustum_indices():
                    self._frame(int(j))
                self._frames_ready.set()
                with self._lock:
                    self._update_frustums()
                self._frames_drawn.set()

            self._frames_thread = threading.Thread(target=load, name="viewer-frames", daemon=True)
            self._frames_thread.start()
        return self._frames_ready.is_set()

    def _frame(self, j: int) -> np.ndarray | None:
        cam = self.data.camera
        if not cam.frames and cam.video is None:
            return None
        if j not in self._frame_cache:
            import cv2

            if cam.frames:
                img = cv2.imread(str(cam.frames[j]), cv2.IMREAD_COLOR)
            else:
                img = self._video_frames().get(j)
            if img is not None:
                h, w = img.shape[:2]
                W = min(w, self.settings.frame_width_px)
                img = cv2.resize(img, (W, max(1, round(h * W / w))), interpolation=cv2.INTER_AREA)[..., ::-1]
            self._frame_cache[j] = None if img is None else np.ascontiguousarray(img)
        return self._frame_cache[j]

    def _video_frames(self) -> dict[int, np.ndarray]:
        """The drawn cameras' frames, decoded in one pass over the video (seeking is slow)."""
        if not hasattr(self, "_video_cache"):
            import cv2

            wanted = set(self._frustum_indices().tolist())
            cap, out, j = cv2.VideoCapture(str(self.data.camera.video)), {}, 0
            while j <= max(wanted):
                ok, img = cap.read() if j in wanted else (cap.grab(), None)
                if not ok:
                    break
                if img is not None:
                    out[j] = img
                j += 1
            cap.release()
            self._video_cache = out
        return self._video_cache

    def _frustum_indices(self) -> np.ndarray:
        n = len(self.data.camera.T_oc_cam)
        return np.unique(np.linspace(0, n - 1, min(n, self.settings.max_frustums)).round().astype(int))

    # ----- panels -----

    def _build_gui(self) -> None:
        gui, d = self.server.gui, self.data
        gui.configure_theme(control_width="large")
        gui.add_markdown(f"**colonmatch** · `{d.root.name}` · {len(d.centers_mm)} patches, "
                         f"{len(d.vertices):,} vertices")
        with gui.add_folder("Heatmap"):
            self._method = gui.add_dropdown("Method", d.method_names, initial_value=self.method)
            self._cmap = gui.add_dropdown("Colormap", COLORMAPS, initial_value=self.scale.cmap)
            self._log = gui.add_checkbox("Log σ", initial_value=False)
            self._range = gui.add_multi_slider("σ range (mm)", *self._slider_limits(), initial_value=(
                self.scale.vmin, self.scale.vmax))
            self._legend = gui.add_html(self.scale.legend_html(f"σ of {self.method} (mm)"))
        with gui.add_folder("Selected patch"):
            self._info = gui.add_markdown(selection_markdown(self.data, self.scores, self.selected))
            self._fly = gui.add_button("Fly to (view from the lumen)")
            self._show_cloud = gui.add_checkbox("OC cloud on this patch", initial_value=True,
                                                disabled=d.cloud_oc is None)
            self._show_cameras = gui.add_checkbox("OC cameras on the match (Fig. 5)", initial_value=True,
                                                  disabled=d.camera is None)
            self._show_markers = gui.add_checkbox("Patch markers", initial_value=True)
        with gui.add_folder("Ranked list"):
            self._rows = [gui.add_button(f"#{i + 1}") for i in range(min(self.settings.top_k,
                                                                          len(d.centers_mm)))]
        with gui.add_folder("σ over all patches (Fig. 6)"):
            self._chart = gui.add_plotly(sigma_figure(self.data, self.scores, self.selected, log=self.scale.log), aspect=1.2)
        with gui.add_folder("Polyps (Table 1)"):
            self._table = gui.add_markdown(polyp_table_markdown(self.data, self.scores))
        with gui.add_folder("Export"):
            self._download = gui.add_button("Download scores.csv")
            self._export = gui.add_button("Export scene as HTML")
        if d.notes:
            with gui.add_folder("Notes", expand_by_default=False):
                gui.add_markdown("\n".join(f"- {n}" for n in d.notes))

        self._method.on_update(lambda _: self._guarded(lambda: self.set_method(self._method.value)))
        self._cmap.on_update(lambda _: self._guarded(lambda: self.set_scale(cmap=self._cmap.value)))
        self._log.on_update(lambda _: self._guarded(lambda: self.set_scale(log=self._log.value)))
        self._range.on_update(lambda _: self._guarded(
            lambda: self.set_scale(vmin=self._range.value[0], vmax=self._range.value[1])))
        self._fly.on_click(lambda ev: ev.client is not None and self.fly_to(ev.client))
        self._show_cloud.on_update(lambda _: self._update_selection())
        self._show_cameras.on_update(lambda _: self._update_frustums())
        self._show_markers.on_update(lambda _: setattr(self._markers, "visible", self._show_markers.value))
        for i, row in enumerate(self._rows):
            row.on_click(lambda _ev, i=i: self.select(int(self.scores.top(len(self._rows))[i])))
        self._download.on_click(lambda ev: ev.client is not None and ev.client.send_file_download(
            "scores.csv", d.scores_csv.read_bytes(), save_immediately=True))
        self._export.on_click(lambda ev: ev.client is not None and ev.client.send_file_download(
            "colonmatch_scene.html", self.export_html().encode(), save_immediately=True))

    def _guarded(self, fn) -> None:
        """Run a GUI handler unless the change came from ``_sync_gui`` itself."""
        if not self._syncing:
            fn()

    def _sync_gui(self) -> None:
        """Show the app's state in the controls without their handlers firing back."""
        self._syncing = True
        try:
            self._method.value = self.method
            lo, hi = self._slider_limits()[:2]
            self._range.min, self._range.max = lo, hi
            self._range.step = self._slider_limits()[2]
            self._range.value = (float(np.clip(self.scale.vmin, lo, hi)), float(np.clip(self.scale.vmax, lo, hi)))
            self._log.value = self.scale.log
        finally:
            self._syncing = False

    def _slider_limits(self) -> tuple[float, float, float]:
        s = self.scores.sigma
        hi = float(np.nanmax(s))
        step = float(10 ** np.floor(np.log10(max(hi, 1e-9) / 500)))
        return 0.0, float(np.ceil(hi / step) * step), step

    def _update_ranked_list(self) -> None:
        m = self.scores
        for row, k in zip(self._rows, m.top(len(self._rows)), strict=False):
            row.label = ranked_label(self.data, m, int(k))

    def _update_chart(self) -> None:
        if hasattr(self, "_chart"):
            self._chart.figure = sigma_figure(self.data, self.scores, self.selected, log=self.scale.log)

    def _update_table(self) -> None:
        if hasattr(self, "_table"):
            self._table.content = polyp_table_markdown(self.data, self.scores)

    # ----- clicks -----

    def _on_marker_click(self, event) -> None:
        if event.instance_index is not None:
            self.select(int(event.instance_index))

    def _on_mesh_click(self, event) -> None:
        hit = self._ray_hit(np.asarray(event.ray_origin), np.asarray(event.ray_direction))
        if hit is not None:
            self.select(int(np.argmin(np.linalg.norm(self.data.centers_mm - hit, axis=1))))

    def _ray_hit(self, origin: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
        """The first point where the ray meets the colon wall (viser sends rays, not hits)."""
        import open3d as o3d

        if self._raycaster is None:
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(self.data.vertices.astype(np.float32)),
                                o3d.core.Tensor(self.data.faces.astype(np.uint32)))
            self._raycaster = scene
        ray = o3d.core.Tensor(np.concatenate([origin, direction])[None].astype(np.float32))
        t = float(self._raycaster.cast_rays(ray)["t_hit"].numpy()[0])
        return origin + t * direction if np.isfinite(t) else None



def serve(result_dir: str | Path, *, host: str = "127.0.0.1", port: int = 8080, block: bool = True,
          settings: ViewSettings = ViewSettings()) -> ViewerApp:
    """Load ``result_dir`` and serve the viewer.

    Args:
        result_dir: a result folder (ctc/, score/, recon/) or its score folder.
        host: interface to listen on; 127.0.0.1 keeps it on this machine.
        port: TCP port; 0 picks a free one; a taken port moves to the next free one.
        block: serve until interrupted (Ctrl-C), then stop.
    Raises:
        InputError: a missing or corrupt file, named, before any server starts.
    """
    import viser

    t0 = time.perf_counter()
    data = load_result(result_dir)
    server = viser.ViserServer(host=host, port=port if port else _free_port(host), verbose=False)
    try:
        app = ViewerApp(data, server, settings=settings)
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


def _subsample(a: np.ndarray, n: int) -> np.ndarray:
    return a if len(a) <= n else a[np.linspace(0, len(a) - 1, n).astype(int)]

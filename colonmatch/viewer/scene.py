"""The 3-D scene: the colon as a σ heatmap, patch markers, the best match, the selection, the OC cloud.

``ColonScene`` owns the scene nodes and redraws them from what the app passes in; it keeps
no method, scale or selection of its own. The OC cameras live in ``viewer.cameras``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from colonmatch.transforms import apply_T
from colonmatch.viewer.data import MethodScores, ResultData
from colonmatch.viewer.geometry import icosphere, overview_camera
from colonmatch.viewer.glb import mesh_glb
from colonmatch.viewer.settings import ViewSettings

MARKER_RGB = {"polyp": (230, 40, 40), "fold": (120, 170, 255), "wall": (235, 235, 235)}
BEST_RGB, TRUE_RGB, SELECTED_RGB, CLOUD_RGB = (255, 190, 0), (40, 200, 80), (0, 220, 255), (255, 120, 60)


class ColonScene:
    """The scene nodes of one result on one viser server.

    Args:
        server: the ``viser.ViserServer``.
        data: the loaded result.
        settings: the viewer's knobs (marker radius, cloud sub-sampling).
        facing_patch: the overview camera looks at the outside of this patch (the best match).
        on_marker_click: called with viser's click event on a patch marker.
        on_mesh_click: called with viser's click event on the colon wall (it carries the ray).
    """

    def __init__(self, server, data: ResultData, settings: ViewSettings, *, facing_patch: int,
                 on_marker_click: Callable, on_mesh_click: Callable):
        self.server, self.data, self.settings = server, data, settings
        self._on_mesh_click = on_mesh_click
        scene, d = server.scene, data
        scene.set_up_direction("+z")
        # Neutral light: the default environment map tints the colormap blue, and shadows
        # from the default lights would darken the view from inside the lumen.
        scene.configure_environment_map(None)
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.add_light_ambient("/light/ambient", intensity=1.6)
        position, centre, extent = overview_camera(d.vertices, facing=-d.normals[facing_patch])
        cam = server.initial_camera
        cam.look_at, cam.position = centre, position
        cam.near, cam.far = max(extent * 1e-4, 0.05), extent * 20
        sphere_v, sphere_f = icosphere()
        r = settings.marker_radius_mm
        self.markers = scene.add_batched_meshes_simple(
            "/patches", sphere_v * r, sphere_f,
            batched_wxyzs=np.tile([1.0, 0, 0, 0], (len(d.centers_mm), 1)),
            batched_positions=d.centers_mm.astype(np.float32),
            batched_scales=np.where(d.labels == "polyp", 2.0, 1.0).astype(np.float32),
            batched_colors=np.array([MARKER_RGB.get(lab, MARKER_RGB["wall"]) for lab in d.labels], np.uint8),
            lod="off")
        self.markers.on_click(on_marker_click)
        self._best = scene.add_icosphere("/best", radius=2.5 * r, color=BEST_RGB, opacity=0.6)
        self._best_label = scene.add_label("/best/label", "best match", anchor="bottom-left")
        self._sel = scene.add_icosphere("/selected", radius=2.2 * r, color=SELECTED_RGB, wireframe=True)
        self._add_polyp_labels()
        self.colon = None

    def _add_polyp_labels(self) -> None:
        d, r = self.data, self.settings.marker_radius_mm
        for k in np.flatnonzero(d.polyp_ids >= 0):
            pid = int(d.polyp_ids[k])
            text = f"polyp {pid}"
            if pid in d.polyp_diameters:
                text += f" ({d.polyp_diameters[pid]:g} mm)"
            if pid == d.target_polyp_id:
                text += " = true match"
                self.server.scene.add_icosphere(f"/polyps/{pid}/true", radius=4.5 * r, color=TRUE_RGB,
                                                wireframe=True, position=d.centers_mm[k])
            self.server.scene.add_label(f"/polyps/{pid}/label", text, anchor="top-right",
                                        position=d.centers_mm[k] + d.normals[k] * 2 * r)

    def show_heatmap(self, vertex_rgb: np.ndarray) -> None:
        """Send the colon with ``vertex_rgb`` ((V, 3) uint8) as a double-sided GLB."""
        d = self.data
        glb = mesh_glb(d.vertices, d.faces, vertex_rgb, normals=d.vertex_normals)
        self.colon = self.server.scene.add_glb("/colon", glb)     # replaces the previous one
        self.colon.on_click(self._on_mesh_click)

    def show_best(self, m: MethodScores) -> None:
        """Mark ``m``'s best match and label it with its σ."""
        d, best = self.data, m.best
        self._best.position = d.centers_mm[best] + d.normals[best] * self.settings.marker_radius_mm
        self._best_label.text = f"best match ({m.name}): patch {best}, σ {m.sigma[best]:.3g} mm"

    def show_selection(self, k: int, T_ct_oc: np.ndarray | None, *, show_cloud: bool,
                       colour_by: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        """Ring patch ``k``; put the OC cloud on it through ``T_ct_oc`` (4×4), if given and wanted.

        ``colour_by`` maps the registered points (M, 3) to (M, 3) uint8 colours (the residual
        scale); None keeps the cloud's own colours. Without a transform (no transforms.npz)
        the cloud stays where it was.
        """
        d = self.data
        self._sel.position = d.centers_mm[k]
        if T_ct_oc is None:
            return
        if d.cloud_oc is not None and show_cloud:
            n = self.settings.max_cloud_points
            pts = apply_T(T_ct_oc, _subsample(d.cloud_oc, n))
            if colour_by is not None:
                col = colour_by(pts)
            elif d.cloud_colors is not None:
                col = _subsample(d.cloud_colors, n)
            else:
                col = np.array(CLOUD_RGB, np.uint8)
            self.server.scene.add_point_cloud("/oc/cloud", pts.astype(np.float32), col,
                                              point_size=0.15, precision="float32", point_shape="circle")
        else:
            self.server.scene.remove_by_name("/oc/cloud")

    def show_markers(self, visible: bool) -> None:
        self.markers.visible = bool(visible)


def _subsample(a: np.ndarray, n: int) -> np.ndarray:
    return a if len(a) <= n else a[np.linspace(0, len(a) - 1, n).astype(int)]

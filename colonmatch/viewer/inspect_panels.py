"""The panels that check a match against the CT: the scope's frame beside the virtual
endoscopy from the registered camera, and the CT slices through the patch.

``ScopePanel``: for the selected patch and method, frame ``j`` of the sweep and the CTC colon
rendered from that frame's camera placed by the patch's ``T_ct_oc`` (``viewer.endoscopy``),
shown stacked, blended or flickering, with the line-up figure; the viewer camera can jump to
the registered scope, and the pair downloads as a PNG.
``CTPanel``: axial, coronal and sagittal slices through the patch centre with the
patch and the registered OC points (coloured by their distance to the wall) drawn on them.

Both build their handles and redraw from what the app passes in (``viewer.app``); the heavy
objects (ray-casting scene, frame stream, CT) are made once.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

from colonmatch.viewer.endoscopy import VirtualEndoscope
from colonmatch.viewer.geometry import viewer_camera
from colonmatch.viewer.lineup import blend, image_lineup, side_by_side
from colonmatch.viewer.sweep import FrameReader, Sweep

SHOW_MODES = ("stacked", "blend", "flicker")
FLICKER_S = 0.6


def stacked(real: np.ndarray, virtual: np.ndarray, *, gap_px: int = 4) -> np.ndarray:
    """The frame above, the rendering below: fits the side panel (frames are wide)."""
    pair = side_by_side(real, virtual, gap_px=gap_px)
    w = real.shape[1]
    return np.concatenate([pair[:, :w], np.zeros((gap_px, w, 3), np.uint8),
                           pair[:, w + gap_px:]], axis=0)


def png_bytes(rgb: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


class ScopePanel:
    """The "Scope vs CT" folder.

    Args:
        gui: the server's ``gui`` API.
        sweep: the OC sweep (``viewer.sweep.load_sweep``).
        endoscope: the virtual endoscopy of the CTC colon.
        frames: the sweep's frames, or None when the video is not readable (renderings only).
        display_width_px: the images are upscaled to at least this width for the panel.
    """

    def __init__(self, gui, sweep: Sweep, endoscope: VirtualEndoscope,
                 frames: FrameReader | None, *, display_width_px: int = 480):
        self.sweep, self.endoscope, self.frames = sweep, endoscope, frames
        self.display_width_px = display_width_px
        self.real: np.ndarray | None = None
        self.virtual: np.ndarray | None = None
        self.T_ct_cam: np.ndarray | None = None
        self.render_s = float("nan")
        self._tick = 0
        self._stop = threading.Event()
        k = sweep.intrinsics
        blank = np.zeros((2 * k.height + 4, k.width, 3), np.uint8)
        with gui.add_folder("Scope vs CT (registered camera)"):
            self.frame = gui.add_slider("OC frame", 0, max(len(sweep) - 1, 1), 1,
                                        initial_value=len(sweep) // 2,
                                        disabled=len(sweep) < 2)
            self.mode = gui.add_dropdown("Show", SHOW_MODES, initial_value="stacked")
            self.alpha = gui.add_slider("Blend: scope 0 … CT 1", 0.0, 1.0, 0.05, initial_value=0.5)
            self.sigma_colours = gui.add_checkbox("σ colours on the CT", initial_value=False)
            self.image = gui.add_image(self._display(blank), label="scope (top) · CT (bottom)",
                                       format="png")
            self.figure = gui.add_markdown("")
            self.fly = gui.add_button("Fly to the registered scope")
            self.download = gui.add_button("Download scope | CT (PNG)")
        self._flicker = threading.Thread(target=self._flicker_loop, daemon=True)
        self._flicker.start()

    def update(self, T_ct_oc: np.ndarray | None, vertex_rgb: np.ndarray | None) -> None:
        """Render frame ``self.frame.value`` from the camera ``T_ct_oc`` puts it at and show it
        beside the real frame; None (no transforms) leaves a note. ``vertex_rgb``: the σ
        colours, given when the "σ colours" box is ticked (None: plain shading)."""
        import time

        if T_ct_oc is None:
            self.figure.content = "No transform for this patch (transforms.npz missing)."
            return
        j = int(self.frame.value)
        t0 = time.perf_counter()
        self.T_ct_cam = self.sweep.T_ct_cam(T_ct_oc, j)
        r = self.endoscope.render(self.T_ct_cam, self.sweep.intrinsics, vertex_rgb=vertex_rgb)
        self.render_s = time.perf_counter() - t0
        self.virtual = r.image_rgb
        self.real = self.frames(j) if self.frames is not None else None
        if self.real is None:
            self.figure.content = (f"Frame {j}: the video is not readable here, only the CT "
                                   f"view is shown. Render {1000 * self.render_s:.0f} ms.")
        else:
            score = image_lineup(self.real, r.image_rgb)
            self.figure.content = (
                f"Frame {j} of {len(self.sweep)}: line-up **{score:.2f}** (band-passed "
                f"luminance correlation; ≥ 0.85 on every frame of a right match on the "
                f"phantom, ≤ 0.6 mean for wrong ones); wall hit in {100 * r.hit.mean():.0f} % "
                f"of the view. Render {1000 * self.render_s:.0f} ms.")
        self.show()

    def composite(self) -> np.ndarray | None:
        """What the panel shows now (at the processed frame size)."""
        if self.virtual is None:
            return None
        real = self.real if self.real is not None else np.zeros_like(self.virtual)
        mode = self.mode.value
        if mode == "blend":
            return blend(real, self.virtual, self.alpha.value)
        if mode == "flicker":
            return self.virtual if self._tick % 2 else real
        return stacked(real, self.virtual)

    def show(self) -> None:
        img = self.composite()
        if img is not None:
            self.image.image = self._display(img)

    def side_by_side_png(self) -> bytes | None:
        """The real frame and the rendering side by side, at the processed size, as PNG."""
        if self.virtual is None:
            return None
        real = self.real if self.real is not None else np.zeros_like(self.virtual)
        return png_bytes(side_by_side(real, self.virtual))

    def fly_to(self, client) -> None:
        """Put ``client``'s camera at the registered scope, with its field of view."""
        if self.T_ct_cam is None:
            return
        cam = viewer_camera(self.T_ct_cam, self.sweep.intrinsics)
        with client.atomic():
            client.camera.position = cam.position      # this order: position drags look_at
            client.camera.up_direction = cam.up_direction
            client.camera.look_at = cam.look_at
            client.camera.fov = cam.fov_y

    def stop(self) -> None:
        self._stop.set()

    def _display(self, img: np.ndarray) -> np.ndarray:
        import cv2

        f = max(1, int(np.ceil(self.display_width_px / img.shape[1])))
        return img if f == 1 else cv2.resize(img, None, fx=f, fy=f,
                                             interpolation=cv2.INTER_NEAREST)

    def _flicker_loop(self) -> None:
        while not self._stop.wait(FLICKER_S):
            if self.mode.value == "flicker" and self.virtual is not None:
                self._tick += 1
                try:
                    self.show()
                except Exception:         # a closed server: the loop ends with it
                    return


class CTPanel:
    """The "CT slices" folder: axial, coronal and sagittal through the selected patch.

    Args:
        gui: the server's ``gui`` API.
        slices: the run's CT (``viewer.slices.CTSlices``), read by reference.
        windows: the window presets offered.
        size_mm, px: the field of each slice and its pixels.
    """

    def __init__(self, gui, slices, windows: tuple[str, ...], *, size_mm: float = 80.0,
                 px: int = 256, on_change: Callable | None = None):
        self.slices, self.size_mm, self.px = slices, size_mm, px
        blank = np.zeros((px, px, 3), np.uint8)
        with gui.add_folder("CT slices", expand_by_default=False):
            self.window = gui.add_dropdown("Window", windows, initial_value=windows[0])
            self.legend = gui.add_markdown("")
            self.images = {name: gui.add_image(blank, label=name, format="jpeg")
                           for name in ("axial", "coronal", "sagittal")}

    def update(self, center_mm: np.ndarray, *, patch_points_mm: np.ndarray | None,
               oc_points_mm: np.ndarray | None, oc_colors: np.ndarray | None) -> None:
        from colonmatch.viewer.slices import overlay, resolve_window

        w = resolve_window(self.window.value)
        imgs = self.slices.render(center_mm, window=w, size_mm=self.size_mm, px=self.px)
        imgs = overlay(imgs, center_mm, outline_mm=patch_points_mm, points_mm=oc_points_mm,
                       point_colors=oc_colors, size_mm=self.size_mm)
        for name, handle in self.images.items():
            handle.image = imgs[name]
        self.legend.content = (f"{w.describe()}; {self.size_mm:g} mm field, 1 cm bar. Amber: "
                               "the patch; dots: the registered OC points, coloured by their "
                               "distance to the wall. Axial: patient's right on the left.")

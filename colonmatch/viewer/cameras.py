"""The OC sweep's cameras in CT space, through a registration's transform, with their frames (Fig. 5).

Decoding the frame images (a video pass, ~3 s for the phantom's 1920×540 sweep) runs in a
thread started by the first draw, so the viewer opens at once; the frustums are drawn
without images first and redrawn with them when decoding is done.
"""

from __future__ import annotations

import threading

import numpy as np

from colonmatch.transforms import R_to_quat, registered_camera
from colonmatch.viewer.data import ResultData
from colonmatch.viewer.geometry import frustum_unit
from colonmatch.viewer.settings import ViewSettings


class OcCameras:
    """The drawn OC camera frustums of one result.

    Attributes:
        handles: the frustum nodes now in the scene (one list, updated in place).
        frames_ready: set once the frame images are decoded.
        frames_drawn: set once they are on the frustums.
    """

    def __init__(self, server, data: ResultData, settings: ViewSettings, *, lock: threading.RLock):
        """``lock`` is held while drawing: the app's, so the decoding thread's redraw never
        interleaves with the app's own scene updates."""
        self.server, self.data, self.settings = server, data, settings
        self.handles: list = []
        self.frames_ready = threading.Event()
        self.frames_drawn = threading.Event()
        self._lock = lock
        self._T_ct_oc: np.ndarray | None = None
        self._images: dict[int, np.ndarray] = {}
        self._thread: threading.Thread | None = None

    def draw(self, T_ct_oc: np.ndarray | None) -> None:
        """Draw the cameras through ``T_ct_oc`` (4×4 similarity), or remove them (None)."""
        with self._lock:
            self._T_ct_oc = T_ct_oc
            for h in self.handles:
                h.remove()
            self.handles.clear()         # the same list: whoever holds it sees the new frustums
            cam = self.data.camera
            if cam is None or T_ct_oc is None:
                return
            with_images = self._frames_loaded()
            fov = float(cam.fov_y if cam.fov_y is not None else np.deg2rad(60))
            for j in self._frustum_indices():
                T = registered_camera(T_ct_oc, cam.T_oc_cam[j])
                q = R_to_quat(T[:3, :3])
                self.handles.append(self.server.scene.add_camera_frustum(
                    f"/oc/cameras/{j:05d}", fov=fov, aspect=float(cam.aspect),
                    scale=self.settings.frustum_depth_mm * frustum_unit(fov, float(cam.aspect)),
                    thickness=0.05, color=(255, 255, 255),
                    image=self._images.get(int(j)) if with_images else None, wxyz=(q[3], q[0], q[1], q[2]),
                    position=T[:3, 3]))

    def stop(self) -> None:
        """Wait for the decoding thread (so that no redraw reaches a stopped server)."""
        if self._thread is not None:
            self._thread.join(timeout=30)

    def _frames_loaded(self) -> bool:
        """True once the frame images are decoded; the first call starts decoding them."""
        cam = self.data.camera
        if not cam.frames and cam.video is None:
            return False
        if self._thread is None:
            def load():
                self._images = self._decode()
                self.frames_ready.set()
                self.draw(self._T_ct_oc)       # the latest transform, now with images
                self.frames_drawn.set()

            self._thread = threading.Thread(target=load, name="viewer-frames", daemon=True)
            self._thread.start()
        return self.frames_ready.is_set()

    def _decode(self) -> dict[int, np.ndarray]:
        """The drawn cameras' frames, RGB, resized to ``frame_width_px`` wide."""
        import cv2

        cam = self.data.camera
        if cam.frames:
            raw = {int(j): cv2.imread(str(cam.frames[j]), cv2.IMREAD_COLOR) for j in self._frustum_indices()}
        else:
            raw = self._video_frames()
        out = {}
        for j, img in raw.items():
            if img is None:
                continue
            h, w = img.shape[:2]
            W = min(w, self.settings.frame_width_px)
            small = cv2.resize(img, (W, max(1, round(h * W / w))), interpolation=cv2.INTER_AREA)
            out[j] = np.ascontiguousarray(small[..., ::-1])
        return out

    def _video_frames(self) -> dict[int, np.ndarray]:
        """The drawn cameras' frames (BGR), decoded in one pass over the video (seeking is slow)."""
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
        return out

    def _frustum_indices(self) -> np.ndarray:
        n = len(self.data.camera.T_oc_cam)
        return np.unique(np.linspace(0, n - 1, min(n, self.settings.max_frustums)).round().astype(int))

"""Geometry helpers of the viewer: cameras, frusta, marker mesh (CT mm)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from colonmatch.io.intrinsics import Intrinsics
from colonmatch.transforms import R_to_quat


def overview_camera(vertices: np.ndarray, facing: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, float]:
    """(position, look_at, extent): the whole colon from outside.

    Seen along its least-spread axis, on the side ``facing`` points to (the outside of the
    best match, so that it is in view), a little from above.
    """
    v = vertices[:: max(1, len(vertices) // 20000)].astype(np.float64)
    centre = (v.min(0) + v.max(0)) / 2
    extent = float(np.linalg.norm(v.max(0) - v.min(0)))
    view = np.linalg.svd(v - v.mean(0), full_matrices=False)[2][2]
    if facing is not None:
        f = np.asarray(facing, float) / np.linalg.norm(facing)
        view = (view if view @ f >= 0 else -view) + f
    view = view / np.linalg.norm(view) + np.array([0.0, 0.0, 0.35])
    return centre + view / np.linalg.norm(view) * extent * 0.75, centre, extent


def fly_to_pose(center: np.ndarray, normal: np.ndarray, distance_mm: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera (position, look_at, up) ``distance_mm`` inside the lumen along the patch normal."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    up = np.array([0.0, 0.0, 1.0])
    up = up - n * (up @ n)
    if np.linalg.norm(up) < 1e-6:
        up = np.array([0.0, 1.0, 0.0]) - n * n[1]
    return np.asarray(center, float) + n * distance_mm, np.asarray(center, float), up / np.linalg.norm(up)


def frustum_unit(fov: float, aspect: float) -> float:
    """viser's frustum ``scale`` that puts the image plane 1 unit from the origin.

    viser keeps the frustum's volume fixed (``_scene_handles.compute_canonical_frustum_size``).
    """
    return float(np.cbrt(np.tan(fov / 2) ** 2 * aspect / 3))


class ViewerCamera(NamedTuple):
    """A viser client camera (``client.camera``), in the scene's CT mm.

    viser 1.1.1 (``viser/_viser.py``, ``CameraHandle``) follows OpenCV: ``wxyz`` is the
    rotation R of ``P_world = R·p_camera + position``, with the camera looking along its +z,
    its up being −y and its right +x; ``fov`` is the *vertical* field of view in radians.
    Setting ``wxyz`` moves ``look_at`` along +z and keeps the old up direction where it can,
    so set ``position``, then ``up_direction``, then ``look_at`` (``look_at`` after
    ``position``: a position update drags ``look_at`` along), then ``fov``.
    """

    position: np.ndarray       # (3,) camera centre
    wxyz: np.ndarray           # (4,) scalar-first quaternion of R_ct_cam
    fov_y: float               # radians, vertical
    look_at: np.ndarray        # (3,) a point ahead on the optical axis
    up_direction: np.ndarray   # (3,) −y of the camera


def viewer_camera(T_ct_cam: np.ndarray, intrinsics: Intrinsics, *,
                  look_distance_mm: float = 20.0) -> ViewerCamera:
    """viser's camera for "fly to the registered scope": pose, look-at and vertical fov.

    viser's camera is an ideal pinhole with a centred principal point: the fov is the one
    that shows the frame's full height, ``2·atan(H / 2 / fy)`` (the processed frame's;
    the field and resize change ``H`` and ``fy`` alike). The browser's own aspect ratio
    decides the horizontal extent.
    """
    T = np.asarray(T_ct_cam, float)
    q = R_to_quat(T[:3, :3])                       # (x, y, z, w)
    position = T[:3, 3].copy()
    fov = intrinsics.fov_y
    return ViewerCamera(position=position, wxyz=np.array([q[3], q[0], q[1], q[2]]), fov_y=fov,
                        look_at=position + look_distance_mm * T[:3, 2], up_direction=-T[:3, 1])


def icosphere() -> tuple[np.ndarray, np.ndarray]:
    """A unit icosahedron (12 vertices): cheap markers for hundreds of patches."""
    p = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                  [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], float)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    return v.astype(np.float32), f.astype(np.int32)

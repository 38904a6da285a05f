"""The viewer's tuning knobs, shared by its scene, cameras and panels."""

from __future__ import annotations

import dataclasses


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

"""The colonmatch web viewer: the σ heatmap over the CTC colon, in a browser (viser).

``serve(result_dir)`` starts it; ``colonmatch view DIR`` is the command line twin.
"""

from viewer.app import ViewerApp, serve
from viewer.colors import ColorScale, Interpolation, default_range, patch_interpolation
from viewer.data import Camera, MethodScores, ResultData, find_result, load_result
from viewer.geometry import fly_to_pose, overview_camera
from viewer.glb import mesh_glb
from viewer.settings import ViewSettings

__all__ = [
    "Camera",
    "ColorScale",
    "Interpolation",
    "MethodScores",
    "ResultData",
    "ViewSettings",
    "ViewerApp",
    "default_range",
    "find_result",
    "fly_to_pose",
    "load_result",
    "mesh_glb",
    "overview_camera",
    "patch_interpolation",
    "serve",
]

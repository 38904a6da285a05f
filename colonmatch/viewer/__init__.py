"""The colonmatch web viewer: the σ heatmap over the CTC colon, in a browser (viser).

``serve(result_dir)`` starts it (a result folder, or a batch folder); ``colonmatch view DIR``
is the command line twin. The checks of a match against the CT work without a browser too:
``load_sweep`` and ``VirtualEndoscope`` (the CT from the registered scope:
``colonmatch.transforms.registered_camera``), ``image_lineup`` (does it look like the frame?),
``CTSlices`` (the CT through a point), ``write_review`` (a verdict into review.json).
"""

from colonmatch.viewer.app import ViewerApp, serve
from colonmatch.viewer.colors import ColorScale, Interpolation, default_range, patch_interpolation
from colonmatch.viewer.data import Camera, MethodScores, ResultData, load_result
from colonmatch.viewer.endoscopy import VirtualEndoscope
from colonmatch.viewer.geometry import fly_to_pose, overview_camera
from colonmatch.viewer.glb import mesh_glb
from colonmatch.viewer.lineup import image_lineup
from colonmatch.viewer.review import load_review, write_review
from colonmatch.viewer.settings import ViewSettings
from colonmatch.viewer.slices import CTSlices, read_result_ct
from colonmatch.viewer.sweep import load_sweep

__all__ = [
    "CTSlices",
    "Camera",
    "ColorScale",
    "Interpolation",
    "MethodScores",
    "ResultData",
    "ViewSettings",
    "ViewerApp",
    "VirtualEndoscope",
    "default_range",
    "fly_to_pose",
    "image_lineup",
    "load_result",
    "load_review",
    "load_sweep",
    "mesh_glb",
    "overview_camera",
    "patch_interpolation",
    "read_result_ct",
    "serve",
    "write_review",
]

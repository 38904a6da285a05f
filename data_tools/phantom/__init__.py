"""Synthetic colon phantoms with known truth: CT, printed wall, painted-wall video, poses, depth."""

from data_tools.phantom.make import PhantomResult, camera_intrinsics, make_phantom
from data_tools.phantom.settings import PRESETS, PhantomSettings, preset_settings

__all__ = ["PRESETS", "PhantomResult", "PhantomSettings", "camera_intrinsics", "make_phantom", "preset_settings"]

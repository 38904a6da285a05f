"""Synthetic colon phantoms with known truth: CT, printed wall, painted-wall video, poses, depth."""

from colonmatch.phantom.make import PhantomResult, camera_intrinsics, make_phantom
from colonmatch.phantom.settings import PRESETS, PhantomSettings, preset_settings

__all__ = ["PRESETS", "PhantomResult", "PhantomSettings", "camera_intrinsics", "make_phantom", "preset_settings"]

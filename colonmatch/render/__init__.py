"""Rendering a colon wall as a colonoscope sees it: one light model for the phantom's video
and the viewer's virtual endoscopy (:mod:`colonmatch.render.scope`)."""

from colonmatch.render.scope import (
    SHADINGS,
    Appearance,
    LightSettings,
    ScopeImage,
    ScopeRenderer,
    WallHits,
    auto_gain,
    expose,
    ray_directions_cam,
    vignette,
)

__all__ = ["SHADINGS", "Appearance", "LightSettings", "ScopeImage", "ScopeRenderer", "WallHits",
           "auto_gain", "expose", "ray_directions_cam", "vignette"]

"""Camera intrinsics as DESIGN.md stores them (JSON, full-resolution video)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Literal

import numpy as np

from colonmatch.errors import InputError

CameraModel = Literal["pinhole", "opencv", "fisheye"]
_MODELS = ("pinhole", "opencv", "fisheye")


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Pinhole / OpenCV / OpenCV-fisheye intrinsics in pixels.

    ``dist`` is OpenCV's coefficient vector: (k1, k2, p1, p2[, k3...]) for ``opencv``,
    (k1, k2, k3, k4) for ``fisheye`` (equidistant), empty for ``pinhole``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: CameraModel = "pinhole"
    dist: tuple[float, ...] = ()

    @property
    def K(self) -> np.ndarray:
        """(3, 3) camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, sx: float, sy: float) -> Intrinsics:
        """Intrinsics of the image resized by (sx, sy), pixel-centre convention."""
        return dataclasses.replace(
            self,
            width=int(round(self.width * sx)),
            height=int(round(self.height * sy)),
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
        )

    def upper_field(self) -> Intrinsics:
        """Intrinsics of the upper field (rows 0, 2, 4, ...) of an interlaced frame."""
        return dataclasses.replace(
            self, height=(self.height + 1) // 2, fy=self.fy / 2.0, cy=self.cy / 2.0
        )

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["dist"] = list(self.dist)
        return d


def read_intrinsics(path: str | Path) -> Intrinsics:
    """Read intrinsics JSON; raise :class:`InputError` naming the file and the bad field."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "intrinsics file not found")
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not valid JSON ({exc})") from None
    return intrinsics_from_json(d, source=path)


# Bounds of a usable camera, in pixels. Size: up to 65536 px a side (8K video is 7680).
# Focal length: between 1/1000 of the image's larger side (a field of view over 179.8 degrees)
# and 1000 times it (under 0.06 degrees); an endoscope sees 100-170 degrees (a pinhole fx of
# 0.04-0.4 x the width). Outside that the value is in the wrong unit (mm, m) or broken, and
# fx = 1e-300 overflows the projection. Principal point: within one image size of the image
# (a crop can move it off centre, not a whole image away).
MAX_SIZE_PX = 65536
FOCAL_RATIO = (1e-3, 1e3)
# Distortion vector lengths OpenCV accepts for its pinhole-with-distortion model.
_OPENCV_DIST = (4, 5, 8, 12, 14)


def _shown(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _number(d: dict, key: str, path) -> float:
    """A finite JSON number (a bool, a string or NaN is not one), else InputError."""
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(path, f"{key} must be a number, got {_shown(v)}")
    try:
        f = float(v)
    except OverflowError:               # a JSON integer beyond float range
        f = float("inf")
    if not np.isfinite(f):
        raise InputError(path, f"{key} must be finite, got {_shown(v)}")
    return f


def _size(d: dict, key: str, path) -> int:
    v = _number(d, key, path)
    if not float(v).is_integer():
        raise InputError(path, f"{key} must be a whole number of pixels, got {_shown(d[key])}")
    if not 1 <= v <= MAX_SIZE_PX:
        raise InputError(path, f"{key} must be 1-{MAX_SIZE_PX} pixels, got {_shown(d[key])}")
    return int(v)


def intrinsics_from_json(d, *, source: str | Path) -> Intrinsics:
    """The Intrinsics of a parsed intrinsics JSON object; InputError naming ``source`` and the
    field. Every value is checked: finite numbers, whole positive sizes, focal lengths within
    :data:`FOCAL_RATIO` of the image size, the principal point near the image."""
    path = source
    if not isinstance(d, dict):
        raise InputError(path, f"expected a JSON object {{width, height, fx, fy, cx, cy, ...}}, "
                         f"got {'null' if d is None else type(d).__name__}")
    missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if k not in d]
    if missing:
        raise InputError(path, f"missing field(s) {', '.join(missing)}")
    model = d.get("model", "pinhole")
    if not isinstance(model, str) or model not in _MODELS:
        raise InputError(path, f"unknown camera model {_shown(model)}; valid: {', '.join(_MODELS)}")
    width, height = _size(d, "width", path), _size(d, "height", path)
    fx, fy, cx, cy = (_number(d, k, path) for k in ("fx", "fy", "cx", "cy"))
    lo, hi = FOCAL_RATIO
    n = max(width, height)
    for key, f in (("fx", fx), ("fy", fy)):
        if not lo * n <= f <= hi * n:
            raise InputError(path, f"{key} {f:g} px is outside {lo:g}-{hi:g} x the image's larger "
                             f"side ({n} px): not a focal length in pixels")
    for key, c, n in (("cx", cx, width), ("cy", cy, height)):
        if not -n <= c <= 2 * n:
            raise InputError(path, f"{key} {c:g} px lies more than an image size ({n} px) "
                             "outside the image")
    raw = d.get("dist", [])
    if raw is None:
        raw = []
    if not isinstance(raw, list):
        raise InputError(path, f"dist must be a list of numbers, got {_shown(raw)}")
    dist = tuple(_number({"dist": v}, "dist", path) for v in raw)
    if model == "fisheye" and len(dist) not in (0, 4):
        raise InputError(path, f"fisheye model takes 4 coefficients, got {len(dist)}")
    if model == "opencv" and len(dist) not in (0, *_OPENCV_DIST):
        raise InputError(path, f"opencv model takes {', '.join(map(str, _OPENCV_DIST))} "
                         f"coefficients, got {len(dist)}")
    if model == "pinhole" and any(dist):
        raise InputError(path, "pinhole model takes no distortion; use model opencv or fisheye "
                         "for dist coefficients")
    return Intrinsics(width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy, model=model,
                      dist=dist)


def write_intrinsics(path: str | Path, k: Intrinsics) -> None:
    Path(path).write_text(json.dumps(k.to_json(), indent=2) + "\n")

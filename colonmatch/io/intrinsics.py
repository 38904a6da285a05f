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


def intrinsics_from_json(d, *, source: str | Path) -> Intrinsics:
    """The Intrinsics of a parsed intrinsics JSON object; InputError naming ``source``."""
    path = source
    if not isinstance(d, dict):
        raise InputError(path, f"expected a JSON object, got {type(d).__name__}")
    missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if k not in d]
    if missing:
        raise InputError(path, f"missing field(s) {', '.join(missing)}")
    model = d.get("model", "pinhole")
    if model not in _MODELS:
        raise InputError(path, f"unknown camera model {model!r}; valid: {', '.join(_MODELS)}")
    try:
        k = Intrinsics(
            width=int(d["width"]),
            height=int(d["height"]),
            fx=float(d["fx"]),
            fy=float(d["fy"]),
            cx=float(d["cx"]),
            cy=float(d["cy"]),
            model=model,
            dist=tuple(float(v) for v in d.get("dist", [])),
        )
    except (TypeError, ValueError) as exc:
        raise InputError(path, f"bad value ({exc})") from None
    if k.width <= 0 or k.height <= 0 or k.fx <= 0 or k.fy <= 0:
        raise InputError(path, "width, height, fx and fy must be positive")
    if model == "fisheye" and len(k.dist) not in (0, 4):
        raise InputError(path, f"fisheye model takes 4 coefficients, got {len(k.dist)}")
    return k


def write_intrinsics(path: str | Path, k: Intrinsics) -> None:
    Path(path).write_text(json.dumps(k.to_json(), indent=2) + "\n")

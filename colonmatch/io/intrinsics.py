"""Camera intrinsics as docs/formats.md stores them (JSON, full-resolution video).

The one owner of the intrinsics format: :func:`read_intrinsics` reads the JSON and, by their
suffix, OpenCV's calibration files (``.yaml``/``.yml``/``.xml`` through ``cv2.FileStorage``:
the keys OpenCV's calibration samples write, or a ROS ``camera_info`` YAML);
:func:`write_intrinsics` writes the JSON, atomically, with an optional ``calibration``
record of the fit that produced it (docs/formats.md). Readers ignore keys they do not know.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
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

    @property
    def fov_y(self) -> float:
        """Vertical field of view in radians, ``2·atan(H / 2 / fy)``: that of the ideal pinhole
        (centred principal point) that shows the image's full height (viser's camera)."""
        return float(2.0 * np.arctan2(self.height / 2.0, self.fy))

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


OPENCV_SUFFIXES = (".yaml", ".yml", ".xml")


def read_intrinsics(path: str | Path) -> Intrinsics:
    """Read intrinsics: the JSON, or an OpenCV YAML/XML calibration file (by its suffix).

    Raises:
        InputError: naming the file and the bad or missing field.
    """
    return read_intrinsics_record(path)[0]


def read_intrinsics_record(path: str | Path) -> tuple[Intrinsics, dict]:
    """The intrinsics and what the file says of the fit that produced them.

    Returns:
        (intrinsics, record): ``record`` is the JSON's ``calibration`` object, or what an
        OpenCV file holds of it (``rms_px`` from ``avg_reprojection_error``, ``n_views``,
        ``board``, ``square_size`` in the file's unit); ``{}`` when there is none.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "intrinsics file not found")
    if path.suffix.lower() in OPENCV_SUFFIXES:
        return _read_opencv(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not valid JSON ({exc})") from None
    k = intrinsics_from_json(d, source=path)
    record = d.get("calibration")
    return k, dict(record) if isinstance(record, dict) else {}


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


def write_intrinsics(path: str | Path, k: Intrinsics, *, calibration: dict | None = None) -> None:
    """Write the intrinsics JSON atomically (no half-written file survives a failure).

    Args:
        calibration: the record of the fit (``colonmatch calibrate``), stored under the key
            ``calibration``; readers ignore it.
    """
    from colonmatch.io.atomic import atomic_path

    d = k.to_json()
    if calibration is not None:
        d["calibration"] = calibration
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(d, indent=2) + "\n", encoding="utf-8")
        # The temporary file is private (0600); the intrinsics get the usual mode.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)


# --- OpenCV calibration files (cv2.FileStorage) ------------------------------------------

# ROS camera_info's distortion_model names.
_ROS_MODELS = {"plumb_bob": "opencv", "rational_polynomial": "opencv", "equidistant": "fisheye",
               "fisheye": "fisheye"}


@contextlib.contextmanager
def _opencv_quiet():
    """Silence OpenCV's log while a file is opened: its "Can't open file" lines would bury
    the one error line that names the file."""
    import cv2

    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(level)


def _read_opencv(path: Path) -> tuple[Intrinsics, dict]:
    """Intrinsics from an OpenCV YAML/XML (``camera_matrix``, ``distortion_coefficients``,
    ``image_width``, ``image_height``; ROS's ``{rows, cols, data}`` matrices too)."""
    import cv2

    if path.stat().st_size == 0:
        raise InputError(path, "is empty: not an OpenCV calibration file")
    with _opencv_quiet():
        try:
            fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        except (cv2.error, SystemError) as exc:         # a parse error arrives as SystemError
            reason = str(exc.__cause__ or exc).strip().splitlines()[-1]
            raise InputError(path, f"not a readable OpenCV YAML/XML file ({reason})") from None
    if not fs.isOpened():
        raise InputError(path, "not a readable OpenCV YAML/XML file")
    try:
        K = _fs_matrix(fs, "camera_matrix", path)
        if K is None:
            raise InputError(path, "no camera_matrix (the 3x3 matrix K an OpenCV calibration "
                             "writes)")
        if K.size != 9:
            raise InputError(path, f"camera_matrix must be 3x3, got {K.shape[0]}x{K.shape[1]}")
        K = K.reshape(3, 3)
        scale = max(abs(K[0, 0]), abs(K[1, 1]), 1.0)
        if not np.all(np.isfinite(K)) or np.any(np.abs(K[[1, 2, 2], [0, 0, 1]]) > 1e-9 * scale) \
                or abs(K[2, 2] - 1) > 1e-9:
            raise InputError(path, "camera_matrix is not [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        if abs(K[0, 1]) > 1e-9 * scale:
            raise InputError(path, f"camera_matrix has skew {K[0, 1]:g}; the intrinsics "
                             "format has none (calibrate with zero skew)")
        size = {key: _fs_number(fs, key, path) for key in ("image_width", "image_height")}
        missing = [key for key, v in size.items() if v is None]
        if missing:
            raise InputError(path, f"no {' or '.join(missing)}: the image size the calibration "
                             "is for")
        D = _fs_matrix(fs, "distortion_coefficients", path)
        dist = [] if D is None else [float(v) for v in D.ravel()]
        model = _fs_model(fs, path)
        if model == "opencv" and not any(dist):
            model, dist = "pinhole", []           # no distortion: the plain pinhole
        record = {}
        for key, name in (("avg_reprojection_error", "rms_px"), ("nr_of_frames", "n_views"),
                          ("nframes", "n_views"), ("square_size", "square_size")):
            v = _fs_number(fs, key, path, required=False)
            if v is not None:
                record[name] = int(v) if name == "n_views" else v
        board = [_fs_number(fs, key, path, required=False)
                 for key in ("board_width", "board_height")]
        if None not in board:
            record["board"] = [int(v) for v in board]
    finally:
        fs.release()
    d = {"width": size["image_width"], "height": size["image_height"], "fx": float(K[0, 0]),
         "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]), "model": model,
         "dist": dist}
    return intrinsics_from_json(d, source=path), record


def _fs_number(fs, key: str, path, *, required: bool = True) -> float | None:
    """A number stored under ``key``; None when absent (or, if not ``required``, not a number)."""
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        return None
    if not (node.isInt() or node.isReal()):
        if not required:
            return None
        raise InputError(path, f"{key} must be a number")
    return float(node.real())


def _fs_matrix(fs, key: str, path) -> np.ndarray | None:
    """A matrix under ``key``: OpenCV's ``!!opencv-matrix``, ROS's ``{rows, cols, data}`` or a
    plain list; None when absent."""
    import cv2

    node = fs.getNode(key)
    if node.empty() or node.isNone():
        return None
    if node.isMap() and not node.getNode("dt").empty():
        try:
            m = node.mat()
        except cv2.error:
            m = None
        if m is None:
            raise InputError(path, f"{key} is not a readable matrix")
        return np.asarray(m, np.float64).reshape(m.shape[0], -1)
    shape = None
    if node.isMap():
        shape = tuple(_fs_number(node, k, path) for k in ("rows", "cols"))
        node = node.getNode("data")
    if not node.isSeq() or not all(node.at(i).isInt() or node.at(i).isReal()
                                   for i in range(node.size())):
        raise InputError(path, f"{key} must be a matrix (!!opencv-matrix, {{rows, cols, data}} "
                         "or a list of numbers)")
    values = np.array([node.at(i).real() for i in range(node.size())], np.float64)
    if shape is not None and None not in shape and int(shape[0] * shape[1]) == len(values):
        return values.reshape(int(shape[0]), int(shape[1]))
    if shape is not None and None not in shape:
        raise InputError(path, f"{key} says {shape[0]:g}x{shape[1]:g} but holds {len(values)} "
                         "values")
    return values.reshape(1, -1) if len(values) != 9 else values.reshape(3, 3)


def _fs_model(fs, path) -> str:
    """The camera model: ROS's ``distortion_model``, the OpenCV tutorial's ``fisheye_model``
    flag, or our own ``model``; else ``opencv`` (what ``calibrateCamera`` fits)."""
    node = fs.getNode("distortion_model")
    if not node.empty() and node.isString():
        name = node.string().strip().lower()
        if name not in _ROS_MODELS:
            raise InputError(path, f"unknown distortion_model {name!r}; valid: "
                             f"{', '.join(_ROS_MODELS)}")
        return _ROS_MODELS[name]
    node = fs.getNode("model")
    if not node.empty() and node.isString():
        name = node.string().strip()
        if name not in _MODELS:
            raise InputError(path, f"unknown camera model {name!r}; valid: {', '.join(_MODELS)}")
        return name
    flag = _fs_number(fs, "fisheye_model", path, required=False)
    return "fisheye" if flag else "opencv"

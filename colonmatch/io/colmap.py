"""COLMAP sparse models as pose input: camera poses (images) and intrinsics (cameras).

A model folder holds ``images.txt`` and ``cameras.txt`` (text, COLMAP's
``model_converter --output_type TXT``) or ``images.bin`` and ``cameras.bin``; the binary
form is read through pycolmap when it is installed (``pip install -e '.[peer]'``).

COLMAP stores each registered image's world-to-camera pose, ``QW QX QY QZ TX TY TZ``
(``T_cam_world``, Hamilton quaternion, w first), with OpenCV's camera axes (x right, y down,
z forward); this module returns the inverse, ``T_world_cam``. The world's scale is arbitrary.
COLMAP's pixel coordinates put the centre of the top-left pixel at (0.5, 0.5); the project's
(OpenCV's) at (0, 0): principal points move by -0.5 px.
"""

from __future__ import annotations

import dataclasses
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import Intrinsics, intrinsics_from_json
from colonmatch.io.video import natural_key
from colonmatch.transforms import quat_to_R

# COLMAP model name → (number of parameters, project model). Parameters, in COLMAP's order:
#   SIMPLE_PINHOLE f cx cy; PINHOLE fx fy cx cy; SIMPLE_RADIAL f cx cy k; RADIAL f cx cy k1 k2;
#   OPENCV fx fy cx cy k1 k2 p1 p2; FULL_OPENCV fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6;
#   OPENCV_FISHEYE fx fy cx cy k1 k2 k3 k4 (equidistant, as cv2.fisheye).
CAMERA_MODELS = {
    "SIMPLE_PINHOLE": (3, "pinhole"), "PINHOLE": (4, "pinhole"),
    "SIMPLE_RADIAL": (4, "opencv"), "RADIAL": (5, "opencv"), "OPENCV": (8, "opencv"),
    "FULL_OPENCV": (12, "opencv"), "OPENCV_FISHEYE": (8, "fisheye"),
}


@dataclasses.dataclass(frozen=True)
class ColmapCamera:
    """One line of cameras.txt, as COLMAP wrote it."""

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


@dataclasses.dataclass(frozen=True, eq=False)
class ColmapModel:
    """The registered images of a COLMAP model, in natural order of their names.

    Attributes:
        names: (K,) image NAMEs (paths relative to COLMAP's image folder).
        T_world_cam: (K, 4, 4) camera-to-world poses, in the model's (arbitrary) scale.
        camera_ids: (K,) the camera of each image.
        cameras: camera id → :class:`ColmapCamera` (empty when the model has no cameras file).
        source: the model's images file, for messages.
    """

    names: tuple[str, ...]
    T_world_cam: np.ndarray
    camera_ids: np.ndarray
    cameras: dict[int, ColmapCamera]
    source: str


def read_colmap_model(path: str | Path) -> ColmapModel:
    """Read a COLMAP model folder (text, or binary through pycolmap); every line is checked.

    Args:
        path: the model folder (``sparse/0``), or its ``images.txt`` / ``images.bin``.

    Raises:
        InputError: naming the file and the line, or saying why the model cannot be read.
    """
    path = Path(path)
    folder = path.parent if path.name in ("images.txt", "images.bin") else path
    if folder.is_file():
        raise InputError(path, "is a file, not a COLMAP model folder (a TUM trajectory? give "
                         "--poses-format tum)")
    if not folder.is_dir():
        raise InputError(path, "COLMAP model not found (a folder with images.txt and "
                         "cameras.txt, or images.bin and cameras.bin)")
    if (folder / "images.txt").is_file():
        return _read_text_model(folder)
    if (folder / "images.bin").is_file():
        return _read_binary_model(folder)
    hint = ""
    subs = sorted(p.name for p in folder.glob("*/images.*"))
    if subs or (folder / "sparse").is_dir():
        hint = " (a COLMAP project keeps its models in sparse/0, sparse/1, ...: give one of them)"
    raise InputError(folder, f"no images.txt or images.bin in the folder: not a COLMAP "
                     f"model{hint}")


def _read_binary_model(folder: Path) -> ColmapModel:
    try:
        import pycolmap
    except ImportError:
        raise InputError(folder / "images.bin", "a binary COLMAP model needs pycolmap "
                         "(pip install -e '.[peer]'); or convert it to text: colmap "
                         "model_converter --input_path MODEL --output_path MODEL "
                         "--output_type TXT") from None
    try:
        rec = pycolmap.Reconstruction(str(folder))
    except Exception as exc:          # pycolmap raises plain RuntimeError/ValueError
        raise InputError(folder / "images.bin", f"pycolmap cannot read the model ({exc})") from None
    # One parser for both forms: pycolmap writes the text model COLMAP itself would write.
    with tempfile.TemporaryDirectory(prefix="colonmatch_colmap_") as tmp:
        rec.write_text(tmp)
        model = _read_text_model(Path(tmp))
    return dataclasses.replace(model, source=str(folder / "images.bin"))


def _read_text_model(folder: Path) -> ColmapModel:
    cams_file = folder / "cameras.txt"
    cameras = _read_cameras_txt(cams_file) if cams_file.is_file() else {}
    images = folder / "images.txt"
    try:
        lines = images.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise InputError(images, "not a text file (COLMAP images.txt)") from None
    names, poses, cam_ids, seen = [], [], [], {}
    i = 0
    # COLMAP's own reader: a data line, then the next line, whatever it holds (it may be
    # empty), is that image's POINTS2D.
    while i < len(lines):
        line = lines[i].strip()
        if not line or line.startswith("#"):
            i += 1
            continue
        lineno = i + 1
        parts = line.split()
        if len(parts) < 10:
            raise InputError(images, f"line {lineno}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ "
                             f"CAMERA_ID NAME', got {len(parts)} values")
        try:
            qt = np.array([float(p) for p in parts[1:8]])
            cam_id = int(parts[8])
        except ValueError:
            raise InputError(images, f"line {lineno}: IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID "
                             "must be numbers") from None
        name = " ".join(parts[9:])
        if not np.all(np.isfinite(qt)):
            raise InputError(images, f"line {lineno}: holds NaN or infinite values")
        norm = float(np.linalg.norm(qt[:4]))
        if abs(norm - 1.0) > 1e-3:
            raise InputError(images, f"line {lineno}: quaternion QW QX QY QZ has length "
                             f"{norm:.6g}, not 1")
        if name in seen:
            raise InputError(images, f"line {lineno}: image {name!r} again (first on line "
                             f"{seen[name]})")
        if cameras and cam_id not in cameras:
            raise InputError(images, f"line {lineno}: camera {cam_id} is not in cameras.txt")
        nxt = lines[i + 1].split() if i + 1 < len(lines) else []
        if nxt and (len(nxt) % 3 or not _is_number(nxt[-1])):     # POINTS2D: X Y ID triples
            raise InputError(images, f"line {i + 2}: an image line where the POINTS2D line of "
                             f"line {lineno} should be: images.txt holds two lines per image "
                             "(the second may be empty)")
        seen[name] = lineno
        T_cam_world = np.eye(4)
        T_cam_world[:3, :3] = quat_to_R(np.r_[qt[1:4], qt[0]])   # COLMAP: w first
        T_cam_world[:3, 3] = qt[4:7]
        names.append(name)
        poses.append(_inverse_rigid(T_cam_world))
        cam_ids.append(cam_id)
        i += 2
    if not names:
        raise InputError(images, "no registered images in the model")
    # The frames' own order rule (an image folder's natural order).
    order = sorted(range(len(names)), key=lambda j: natural_key(names[j]))
    return ColmapModel(names=tuple(names[j] for j in order),
                       T_world_cam=np.stack([poses[j] for j in order]),
                       camera_ids=np.array([cam_ids[j] for j in order], dtype=np.int64),
                       cameras=cameras, source=str(images))


def _read_cameras_txt(path: Path) -> dict[int, ColmapCamera]:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise InputError(path, "not a text file (COLMAP cameras.txt)") from None
    cameras: dict[int, ColmapCamera] = {}
    for lineno, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 5:
            raise InputError(path, f"line {lineno}: expected 'CAMERA_ID MODEL WIDTH HEIGHT "
                             f"PARAMS[]', got {len(parts)} values")
        try:
            cam_id, width, height = int(parts[0]), int(parts[2]), int(parts[3])
            params = tuple(float(p) for p in parts[4:])
        except ValueError:
            raise InputError(path, f"line {lineno}: CAMERA_ID WIDTH HEIGHT PARAMS must be "
                             "numbers") from None
        if cam_id in cameras:
            raise InputError(path, f"line {lineno}: camera {cam_id} again")
        cameras[cam_id] = ColmapCamera(cam_id, parts[1], width, height, params)
    return cameras


def camera_intrinsics(cam: ColmapCamera, *, source: str | Path) -> Intrinsics:
    """The project's :class:`Intrinsics` of a COLMAP camera (see :data:`CAMERA_MODELS`).

    Raises:
        InputError: an unsupported model, a wrong parameter count, or values that
            :func:`intrinsics_from_json` refuses.
    """
    if cam.model not in CAMERA_MODELS:
        raise InputError(source, f"camera {cam.camera_id}: COLMAP model {cam.model} is not "
                         f"supported; supported: {', '.join(CAMERA_MODELS)}")
    n, model = CAMERA_MODELS[cam.model]
    p = cam.params
    if len(p) != n:
        raise InputError(source, f"camera {cam.camera_id}: {cam.model} takes {n} parameters, "
                         f"got {len(p)}")
    if cam.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
        fx = fy = p[0]
        cx, cy, extra = p[1], p[2], p[3:]
    else:
        fx, fy, cx, cy, extra = p[0], p[1], p[2], p[3], p[4:]
    # OpenCV's coefficient vectors: (k1, k2, p1, p2[, k3, k4, k5, k6]) and fisheye (k1..k4).
    dist = {"SIMPLE_RADIAL": (*extra, 0.0, 0.0, 0.0), "RADIAL": (*extra, 0.0, 0.0)}.get(
        cam.model, extra)
    return intrinsics_from_json({"width": cam.width, "height": cam.height, "fx": fx, "fy": fy,
                                 "cx": cx - 0.5, "cy": cy - 0.5, "model": model,
                                 "dist": list(dist)}, source=f"{source}: camera {cam.camera_id}")


# COLMAP refines the focal length it is given; a few per cent from a calibration is that
# refinement, a different size or a focal length this far off is another camera or image size.
FOCAL_TOL = 0.2


def check_model_camera(model_k: Intrinsics, k: Intrinsics, *, source: str | Path,
                       intrinsics: str | Path) -> None:
    """The model's camera must be that of the intrinsics given for the frames: the same image
    size, focal lengths within :data:`FOCAL_TOL`. Poses of one camera swept with another's
    intrinsics give a wrong cloud without a word.

    Args:
        source: the model, for the message.
        intrinsics: the intrinsics' name (their file, or "--intrinsics"), for the message.
    """
    def shown(c: Intrinsics) -> str:
        return f"{c.width}x{c.height}, fx {c.fx:.4g}, fy {c.fy:.4g}"

    same_size = (model_k.width, model_k.height) == (k.width, k.height)
    off = max(abs(model_k.fx / k.fx - 1), abs(model_k.fy / k.fy - 1))
    if not same_size or off > FOCAL_TOL:
        what = "image size" if not same_size else f"focal length ({100 * off:.0f} % apart)"
        raise InputError(source, f"its camera ({shown(model_k)}) is not the camera of "
                         f"{intrinsics} ({shown(k)}): the {what} differs. Give the intrinsics "
                         "of the frames COLMAP was given, or a model made from these frames")


def frames_of_images(names: Sequence[str], n_frames: int, *, source: str | Path,
                     frame_names: Sequence[str] | None = None,
                     frame_indices: Sequence[int] | None = None,
                     frame_number_start: int | None = None) -> np.ndarray:
    """The frame (0..n_frames-1) of each image of a model, by the first rule that applies.

    1. ``frame_names`` given (the frames' file names, in frame order): an image is the frame
       of the same file name (its folder part ignored).
    2. Every image name holds a number (the last run of digits in its stem) and they are
       distinct: number − ``frame_number_start`` is the frame's index in its source (the
       video or folder), ``frame_indices`` (default 0..n_frames-1: the whole source). None:
       counted from 0 when an image is numbered 0; for a whole source, from 1 when one is
       numbered ``n_frames`` (ffmpeg's ``%06d.png`` starts at 1); otherwise refused as
       ambiguous. For a whole source, numbers beyond the frames are not frame numbers:
       rule 3 then applies.
    3. Natural order of the names (``2.png`` before ``10.png``), when the model holds one
       image per frame of a whole source.

    An image of a frame not among the given ones (a model of the whole video, frames of a
    part of it) gets -1.

    Returns:
        (K,) frame per image (distinct) or -1.

    Raises:
        InputError: naming ``source`` when no rule gives a consistent answer, or no image is
            one of the frames.
    """
    if frame_names is not None:
        index = {Path(f).name: i for i, f in enumerate(frame_names)}
        pos = np.array([index.get(Path(n).name, -1) for n in names], dtype=np.int64)
        if not np.any(pos >= 0):
            raise InputError(source, f"none of the {len(names)} images ({names[0]!r}, ...) is "
                             f"one of the {len(index)} frames (by file name)")
        return pos
    sel = np.arange(n_frames) if frame_indices is None else \
        np.asarray(frame_indices, dtype=np.int64)
    whole = bool(np.array_equal(sel, np.arange(n_frames)))
    digits = [re.findall(r"[0-9]+", Path(n).stem) for n in names]
    numbered = ""               # why numbers in the names were not taken as frame numbers
    if all(digits):
        nums = np.array([int(d[-1]) for d in digits], dtype=np.int64)
        if len(set(nums.tolist())) == len(nums):
            numbered = (f"the images' numbers {nums.min()}-{nums.max()} do not fit the "
                        f"{n_frames} frames (0-{n_frames - 1})")
            start = frame_number_start
            if start is None:
                if nums.min() == 0:
                    start = 0
                elif whole and nums.max() == n_frames:
                    start = 1
                elif not whole or nums.max() < n_frames:
                    raise InputError(source, f"images numbered {nums.min()}-{nums.max()} for "
                                     f"{n_frames} frames{'' if whole else ' of a sequence'}: "
                                     "cannot tell whether frame 0 is number 0 or 1; give the "
                                     "number of the first frame (frame_number_start)")
            if start is not None:
                src = nums - start
                if whole and src.min() >= 0 and src.max() < n_frames:
                    return src
                if not whole:
                    where = {int(v): i for i, v in enumerate(sel)}
                    pos = np.array([where.get(int(v), -1) for v in src], dtype=np.int64)
                    if np.any(pos >= 0):
                        return pos
                    raise InputError(source, f"no image is one of the frames: images numbered "
                                     f"{nums.min()}-{nums.max()} (from {start}), frames "
                                     f"{sel.min()}-{sel.max()} of their source")
                if frame_number_start is not None:
                    raise InputError(source, f"images numbered {nums.min()}-{nums.max()}, "
                                     f"counted from {start}, do not fit {n_frames} frames")
        else:
            numbered = "the frame numbers in the image names repeat"
    if not whole:
        raise InputError(source, "the frames are part of a sequence and the image names hold "
                         "no distinct frame numbers: cannot tell which images they are")
    if len(names) != n_frames:
        why = numbered or "no frame numbers in their names"
        raise InputError(source, f"{len(names)} images for {n_frames} frames and {why}: "
                         "cannot tell which frames they are")
    return np.arange(n_frames, dtype=np.int64)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _inverse_rigid(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out

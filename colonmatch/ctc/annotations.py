"""Polyp (and fold) annotations in CT mm (LPS): a CTC report's CSV, a 3D Slicer point list
(``.mrk.json``, read by :mod:`colonmatch.io.markups`) or a phantom's truth.json.

A Slicer point gives a polyp's position, its label the polyp's id and its description the
diameter:

- id: the number in a label such as ``3``, ``P3``, ``polyp 3``, ``Polyp-3`` or Slicer's own
  ``F-3``, when every label of the file has one and no two repeat; otherwise the points are
  numbered 1, 2, ... in file order (one rule for the whole file, never a mix).
- diameter: the first length in the description (``8 mm``, ``8.5mm``, ``1.2 cm``); without
  one, :data:`DEFAULT_DIAMETER_MM` and ``diameter_given`` False. The CTC stage uses the
  diameter only as a scale: an annotation may lie up to diameter + 5 mm off the wall, and the
  wall around the polyp is fitted in a ring one to two diameters out to find the polyp's top
  (``colonmatch.ctc.pipeline._polyp_top``). A guess of 10 mm serves the polyps a CTC report
  lists (C-RADS reports those of 6 mm and more; 10 mm is its threshold for "large"): the ring
  then clears polyps up to about 2 cm across, and a point picked on the polyp's surface (as
  one does in Slicer) is at most a few mm off the wall. Give the size where it is known: the
  report shows it.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import re
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError

CSV_HEADER = ("polyp_id", "x", "y", "z", "diameter_mm")
# Polyp diameters a CTC report can give: diminutive polyps start at about 1 mm and the largest
# masses are a few cm; outside 0.5-100 mm the column is in the wrong unit (m, um) or broken.
DIAMETER_MM = (0.5, 100.0)
# A Slicer point without a size in its description (module docstring).
DEFAULT_DIAMETER_MM = 10.0
MAX_POLYP_ID = 2**31 - 1
MARKUPS_SUFFIX = ".mrk.json"
_LABEL_ID = re.compile(r"^\s*(?:polyp|p|f)?\s*[-_#:]?\s*(\d+)\s*$", re.IGNORECASE)
_DIAMETER = re.compile(r"(\d+(?:[.,]\d+)?)\s*(mm|cm)\b", re.IGNORECASE)


@dataclasses.dataclass(frozen=True)
class PolypAnnotation:
    """A reported polyp: ``center_mm`` (3,) is the centre of its base on the wall (or, from a
    Slicer point, wherever it was picked on the polyp). ``diameter_given`` is False when the
    diameter is :data:`DEFAULT_DIAMETER_MM`, not the file's."""

    polyp_id: int
    center_mm: np.ndarray
    diameter_mm: float
    diameter_given: bool = True


@dataclasses.dataclass(frozen=True)
class FoldAnnotation:
    """A haustral fold from a phantom: ridge at arc length ``s_mm``, ``center_mm`` (3,)."""

    fold_id: int
    s_mm: float
    center_mm: np.ndarray
    height_mm: float


@dataclasses.dataclass(frozen=True)
class Annotations:
    """What is known about a CT: polyps always; folds, centreline (K, 3) and the polyp the
    OC sweep looks at (``target_polyp_id``) only from phantoms."""

    polyps: tuple[PolypAnnotation, ...]
    folds: tuple[FoldAnnotation, ...] = ()
    centerline_mm: np.ndarray | None = None
    source: str | None = None
    target_polyp_id: int | None = None


def read_annotations(path: str | Path) -> Annotations:
    """Read a phantom ``truth.json``, a Slicer point list ``.mrk.json`` or a CSV
    ``polyp_id,x,y,z,diameter_mm``. A ``.json`` holding a Slicer ``@schema`` is a point list.

    Raises:
        InputError: naming the file and the row or field that is wrong.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "annotations file not found")
    if path.name.lower().endswith(MARKUPS_SUFFIX):
        return _read_markups(path)
    if path.suffix.lower() == ".json":
        return _read_truth(path)
    if path.suffix.lower() == ".csv":
        return _read_csv(path)
    raise InputError(path, "annotations must be a .csv (polyp_id,x,y,z,diameter_mm), a Slicer "
                     f"point list ({MARKUPS_SUFFIX}) or a truth.json")


def _read_markups(path: Path) -> Annotations:
    from colonmatch.io.markups import read_markup_points

    points = read_markup_points(path)
    ids = [_label_id(p.label) for p in points]
    if None in ids or len(set(ids)) != len(ids):
        ids = list(range(1, len(points) + 1))
    polyps = []
    for pid, p in zip(ids, points, strict=True):
        what = f"point {p.label!r}" if p.label else f"point {pid}"
        diameter = _description_mm(p.description)
        polyp = _polyp(pid, p.position_lps_mm, DEFAULT_DIAMETER_MM if diameter is None else diameter,
                       path, what)
        polyps.append(dataclasses.replace(polyp, diameter_given=diameter is not None))
    return Annotations(tuple(polyps), (), None, str(path))


def _label_id(label: str) -> int | None:
    m = _LABEL_ID.match(label)
    return int(m.group(1)) if m else None


def _description_mm(description: str) -> float | None:
    """The first length in ``description`` in mm (``8 mm``, ``1.2 cm``), or None."""
    m = _DIAMETER.search(description)
    if m is None:
        return None
    value = float(m.group(1).replace(",", "."))
    return value * 10.0 if m.group(2).lower() == "cm" else value


def _vec3(value, path: Path, what: str) -> np.ndarray:
    try:
        v = np.asarray(value, float).reshape(3)
    except (TypeError, ValueError):
        raise InputError(path, f"{what} is not a point [x, y, z]: {value!r}") from None
    if not np.all(np.isfinite(v)):
        raise InputError(path, f"{what} is not finite: {value!r}")
    return v


def _int(value, path: Path, what: str) -> int:
    """An integer id; a bool or a fractional number is not one."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise InputError(path, f"{what} must be an integer, got {value!r}")
    try:
        f = float(value)
    except (ValueError, OverflowError):
        raise InputError(path, f"{what} must be an integer, got {value!r}") from None
    if not f.is_integer():
        raise InputError(path, f"{what} must be an integer, got {value!r}")
    return int(f)


def _number(value, path: Path, what: str) -> float:
    """A finite float; a bool, text or NaN is not one."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise InputError(path, f"{what} must be a number, got {value!r}")
    try:
        f = float(value)
    except ValueError:
        raise InputError(path, f"{what} must be a number, got {value!r}") from None
    except OverflowError:               # a JSON integer beyond float range
        f = float("inf")
    if not np.isfinite(f):
        raise InputError(path, f"{what} is not finite: {value!r}")
    return f


def _polyp(pid, center, diameter, path: Path, what: str) -> PolypAnnotation:
    pid = _int(pid, path, f"{what}: polyp id")
    if pid < 0:
        raise InputError(path, f"{what}: polyp id must be >= 0, got {pid}")
    if pid > MAX_POLYP_ID:             # ids are stored as int64, the viewer's as int32
        raise InputError(path, f"{what}: polyp id {pid} is too large (at most {MAX_POLYP_ID})")
    d = _number(diameter, path, f"{what}: diameter_mm")
    lo, hi = DIAMETER_MM
    if not lo <= d <= hi:
        raise InputError(path, f"{what}: diameter_mm {d:g} is outside {lo:g}-{hi:g} mm "
                         "(not a polyp's size in mm)")
    return PolypAnnotation(pid, _vec3(center, path, f"{what}: centre"), d)


def _read_truth(path: Path) -> Annotations:
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(d, dict) and "@schema" in d and "markups" in d:
            return _read_markups(path)      # a Slicer point list saved as plain .json
        raw_polyps = d["polyps"]
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not valid JSON ({exc})") from None
    except (KeyError, TypeError):
        raise InputError(path, "no 'polyps' list; expected a phantom truth.json") from None
    if not isinstance(raw_polyps, list):
        raise InputError(path, "'polyps' must be a list")
    polyps = []
    for k, p in enumerate(raw_polyps):
        try:
            polyps.append(_polyp(p["id"], p["base_center"], p["diameter_mm"], path, f"polyps[{k}]"))
        except (KeyError, TypeError):
            raise InputError(path, f"polyps[{k}] needs id, base_center and diameter_mm") from None
    folds = []
    raw_folds = d.get("folds") or []
    if not isinstance(raw_folds, list):
        raise InputError(path, "'folds' must be a list")
    for k, f in enumerate(raw_folds):
        try:
            folds.append(FoldAnnotation(_int(f["id"], path, f"folds[{k}].id"),
                                        _number(f["s_mm"], path, f"folds[{k}].s_mm"),
                                        _vec3(f["center"], path, f"folds[{k}].center"),
                                        _number(f.get("height_mm", 0.0), path, f"folds[{k}].height_mm")))
        except (KeyError, TypeError):
            raise InputError(path, f"folds[{k}] needs id, s_mm and center") from None
    centerline = d.get("centerline_mm")
    if centerline is not None:
        try:
            centerline = np.asarray(centerline, float)
        except (TypeError, ValueError):
            raise InputError(path, "centerline_mm must be a list of [x, y, z] points") from None
        if centerline.ndim != 2 or centerline.shape[1] != 3 or len(centerline) < 2:
            raise InputError(path, f"centerline_mm must be (K, 3), got shape {centerline.shape}")
        if not np.all(np.isfinite(centerline)):
            raise InputError(path, "centerline_mm holds NaN or infinite values")
    _check_unique(polyps, path)
    target = d.get("target_polyp_id")
    if target is not None and (isinstance(target, bool) or not isinstance(target, int)
                               or target not in {p.polyp_id for p in polyps}):
        raise InputError(path, f"target_polyp_id {target!r} is not one of the polyps' ids")
    return Annotations(tuple(polyps), tuple(folds), centerline, str(path), target)


def _read_csv(path: Path) -> Annotations:
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except UnicodeDecodeError:
        raise InputError(path, "not a text CSV") from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows or tuple(c.strip() for c in rows[0]) != CSV_HEADER:
        raise InputError(path, f"first line must be the header {','.join(CSV_HEADER)}")
    polyps = []
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(CSV_HEADER):
            raise InputError(path, f"line {line}: expected polyp_id,x,y,z,diameter_mm, got {row}")
        pid, x, y, z, diam = (c.strip() for c in row)
        centre = [_number(v, path, f"line {line}: {name}") for v, name in zip((x, y, z), "xyz", strict=True)]
        polyps.append(_polyp(pid, centre, diam, path, f"line {line}"))
    if not polyps:
        raise InputError(path, "holds no polyp rows")
    _check_unique(polyps, path)
    return Annotations(tuple(polyps), (), None, str(path))


def _check_unique(polyps: list[PolypAnnotation], path: Path) -> None:
    ids = [p.polyp_id for p in polyps]
    if len(set(ids)) != len(ids):
        raise InputError(path, f"polyp ids repeat: {ids}")


def check_in_volume(annotations: Annotations, ct) -> None:
    """InputError when a polyp lies outside ``ct`` (a :class:`colonmatch.io.ct.CTVolume`).

    Checked as soon as the CT is read, before segmenting: a polyp outside the scanned box is
    in another frame (RAS instead of LPS, voxel indices instead of mm) or another case.
    """
    if not annotations.polyps:
        return
    centres = np.array([p.center_mm for p in annotations.polyps], float)
    ijk = ct.physical_to_index(centres)
    size = np.asarray(ct.shape_xyz, float)
    outside = np.any((ijk < -0.5) | (ijk > size - 0.5), axis=1)
    if outside.any():
        p = annotations.polyps[int(np.argmax(outside))]
        corners = ct.index_to_physical(np.array(np.meshgrid(*[(-0.5, n - 0.5) for n in size]))
                                       .reshape(3, -1).T)
        lo, hi = corners.min(0), corners.max(0)     # the scanned box, axis-aligned
        box = ", ".join(f"{a} {lo[i]:.1f}..{hi[i]:.1f}" for i, a in enumerate("xyz"))
        raise InputError(annotations.source or "annotations",
                         f"polyp {p.polyp_id} at {np.round(p.center_mm, 1).tolist()} mm lies outside "
                         f"the CT ({box} mm), far from the colon wall: annotations must be in "
                         "the CT's physical frame (LPS mm), as a DICOM viewer shows it")

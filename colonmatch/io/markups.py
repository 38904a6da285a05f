"""3D Slicer markups (``.mrk.json``): point lists in, point lists out. The one owner of the format.

The format is Slicer's markups JSON (schema ``markups-schema-v1.0.x.json``, Slicer's
``vtkMRMLMarkupsJsonStorageNode``): ``{"@schema", "markups": [{"type", "coordinateSystem",
"coordinateUnits", "controlPoints": [{"id", "label", "description", "position",
"positionStatus", ...}], ...}]}``. Reading follows Slicer's own reader: a missing
``coordinateSystem`` is LPS, a missing ``positionStatus`` is "defined", ``coordinateUnits`` is
mm unless it says um. Only ``Fiducial`` markups (Slicer's point lists) carry points here; lines,
curves, planes and ROIs are skipped. RAS positions become LPS (x and y negated): every point
this module returns or writes is in the CT's physical frame (LPS mm), as the rest of colonmatch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError

# What Slicer writes, and accepts with any minor and patch version (its ACCEPTED_MARKUPS_SCHEMA_REGEX).
SCHEMA = ("https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/"
          "Resources/Schema/markups-schema-v1.0.3.json#")
_SCHEMA_RE = re.compile(r".*markups-schema-v1\.[0-9]+\.[0-9]+\.json#*$")
_UNITS_MM = {"mm": 1.0, "um": 1e-3}
_RAS_TO_LPS = np.array([-1.0, -1.0, 1.0])


@dataclasses.dataclass(frozen=True)
class MarkupPoint:
    """One placed control point: ``position_lps_mm`` (3,) in the CT's physical frame."""

    label: str
    position_lps_mm: np.ndarray
    description: str = ""
    id: str = ""


def read_markups(path: str | Path) -> list[tuple[str, np.ndarray]]:
    """The placed points of a Slicer point-list file as ``(label, position_lps_mm (3,))``.

    Raises:
        InputError: naming the file: not JSON, not a markups file, no point list, an unknown
            coordinate system or unit, a position that is not three finite numbers, no point.
    """
    return [(p.label, p.position_lps_mm) for p in read_markup_points(path)]


def read_markup_points(path: str | Path) -> list[MarkupPoint]:
    """As :func:`read_markups`, with each point's description and id (in file order)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "markups file not found")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:        # ValueError: an int of 4300+ digits
        raise InputError(path, f"not valid JSON ({exc})") from None
    except RecursionError:
        raise InputError(path, "not a markups file: JSON nested too deep") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("markups"), list):
        raise InputError(path, "no 'markups' list: not a Slicer markups (.mrk.json) file")
    schema = doc.get("@schema")
    if not isinstance(schema, str) or not _SCHEMA_RE.match(schema.lower()):
        raise InputError(path, f"'@schema' is {schema!r}, not Slicer's markups-schema-v1.x.y.json")
    points: list[MarkupPoint] = []
    types = []
    for m, markup in enumerate(doc["markups"]):
        if not isinstance(markup, dict):
            raise InputError(path, f"markups[{m}] is not an object")
        types.append(str(markup.get("type")))
        if markup.get("type") != "Fiducial":
            continue
        points += _points(markup, path, f"markups[{m}]")
    if not points:
        found = ", ".join(sorted(set(types))) or "no markup"
        raise InputError(path, f"holds no placed point (point lists, type Fiducial, found: {found})")
    return points


def _points(markup: dict, path: Path, where: str) -> list[MarkupPoint]:
    system = markup.get("coordinateSystem", "LPS")
    if system not in ("LPS", "RAS"):
        raise InputError(path, f"{where}: coordinateSystem {system!r} is neither LPS nor RAS")
    scale = _unit_mm(markup.get("coordinateUnits", "mm"), path, where)
    flip = _RAS_TO_LPS if system == "RAS" else np.ones(3)
    raw = markup.get("controlPoints", [])
    if not isinstance(raw, list):
        raise InputError(path, f"{where}: controlPoints is not a list")
    out = []
    for k, cp in enumerate(raw):
        what = f"{where}.controlPoints[{k}]"
        if not isinstance(cp, dict):
            raise InputError(path, f"{what} is not an object")
        status = cp.get("positionStatus", "defined")
        if status not in ("defined", "preview", "undefined"):
            raise InputError(path, f"{what}: positionStatus {status!r} is not defined/preview/undefined")
        if status != "defined":         # not placed (yet): Slicer shows no point there either
            continue
        pos = cp.get("position")
        if not _finite3(pos):
            raise InputError(path, f"{what}: position must be three finite numbers, got {pos!r}")
        out.append(MarkupPoint(label=_text(cp.get("label", "")), description=_text(cp.get("description", "")),
                               id=_text(cp.get("id", "")),
                               position_lps_mm=np.asarray(pos, float) * scale * flip))
    return out


def _finite3(pos) -> bool:
    """``pos`` is a list of three finite numbers (an integer too large for a float is not)."""
    if not isinstance(pos, list) or len(pos) != 3:
        return False
    try:
        return all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                   for v in pos)
    except OverflowError:
        return False


def _unit_mm(units, path: Path, where: str) -> float:
    """Millimetres per coordinate unit: a UCUM code ("mm", "um") or Slicer's [code, "UCUM", meaning]."""
    if isinstance(units, list) and len(units) == 3 and units[1] == "UCUM":
        units = units[0]
    if units not in _UNITS_MM:
        raise InputError(path, f"{where}: coordinateUnits {units!r} is not mm or um")
    return _UNITS_MM[units]


def _text(value) -> str:
    return value if isinstance(value, str) else "" if value is None else str(value)


def write_markups(path: str | Path, labels: Sequence[str], positions_lps_mm, *,
                  descriptions: Sequence[str] | None = None, name: str = "colonmatch") -> None:
    """Write a Slicer point list (one Fiducial markup, LPS mm), atomically; same input, same bytes.

    Args:
        labels: (N,) the points' labels, shown beside them in Slicer.
        positions_lps_mm: (N, 3) in the CT's physical frame (LPS mm).
        descriptions: (N,) or None; Slicer's control-point description.
        name: the point list's name in Slicer's scene.

    Raises:
        ValueError: arrays of the wrong shape or length, non-finite positions, non-text labels.
    """
    from colonmatch.io.atomic import atomic_path

    P = np.asarray(positions_lps_mm, float)
    P = P.reshape(0, 3) if P.size == 0 else P
    if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
        raise ValueError(f"positions_lps_mm must be (N, 3) finite, got {np.shape(positions_lps_mm)}")
    labels = list(labels)
    descriptions = [""] * len(P) if descriptions is None else list(descriptions)
    if len(labels) != len(P) or len(descriptions) != len(P):
        raise ValueError(f"{len(P)} positions, {len(labels)} labels, {len(descriptions)} descriptions")
    if not all(isinstance(t, str) for t in [*labels, *descriptions, name]):
        raise ValueError("labels, descriptions and name must be text")
    points = [{"id": str(k + 1), "label": label, "description": desc, "associatedNodeID": "",
               "position": [float(v) for v in p], "selected": True, "locked": False,
               "visibility": True, "positionStatus": "defined"}
              for k, (label, desc, p) in enumerate(zip(labels, descriptions, P, strict=True))]
    doc = {"@schema": SCHEMA,
           "markups": [{"type": "Fiducial", "name": name, "coordinateSystem": "LPS",
                        "coordinateUnits": "mm", "locked": False, "fixedNumberOfControlPoints": False,
                        "labelFormat": "%N-%d", "lastUsedControlPointNumber": len(points),
                        "controlPoints": points, "measurements": []}]}
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=4) + "\n", encoding="utf-8")

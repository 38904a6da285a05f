"""Polyp (and fold) annotations: a CTC report's CSV or a phantom's truth.json, in CT mm (LPS)."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError

CSV_HEADER = ("polyp_id", "x", "y", "z", "diameter_mm")


@dataclasses.dataclass(frozen=True)
class PolypAnnotation:
    """A reported polyp: ``center_mm`` (3,) is the centre of its base on the wall."""

    polyp_id: int
    center_mm: np.ndarray
    diameter_mm: float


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
    """Read a phantom ``truth.json`` or a CSV ``polyp_id,x,y,z,diameter_mm``.

    Raises:
        InputError: naming the file and the row or field that is wrong.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "annotations file not found")
    if path.suffix.lower() == ".json":
        return _read_truth(path)
    if path.suffix.lower() == ".csv":
        return _read_csv(path)
    raise InputError(path, "annotations must be a .csv (polyp_id,x,y,z,diameter_mm) or a truth.json")


def _vec3(value, path: Path, what: str) -> np.ndarray:
    try:
        v = np.asarray(value, float).reshape(3)
    except (TypeError, ValueError):
        raise InputError(path, f"{what} is not a point [x, y, z]: {value!r}") from None
    if not np.all(np.isfinite(v)):
        raise InputError(path, f"{what} is not finite: {value!r}")
    return v


def _read_truth(path: Path) -> Annotations:
    try:
        d = json.loads(path.read_text())
        raw_polyps = d["polyps"]
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not valid JSON ({exc})") from None
    except (KeyError, TypeError):
        raise InputError(path, "no 'polyps' list; expected a phantom truth.json") from None
    polyps = []
    for k, p in enumerate(raw_polyps):
        try:
            polyps.append(PolypAnnotation(int(p["id"]), _vec3(p["base_center"], path, f"polyps[{k}].base_center"),
                                          float(p["diameter_mm"])))
        except (KeyError, TypeError, ValueError):
            raise InputError(path, f"polyps[{k}] needs id, base_center and diameter_mm") from None
    folds = []
    for k, f in enumerate(d.get("folds") or []):
        try:
            folds.append(FoldAnnotation(int(f["id"]), float(f["s_mm"]), _vec3(f["center"], path, f"folds[{k}].center"),
                                        float(f.get("height_mm", 0.0))))
        except (KeyError, TypeError, ValueError):
            raise InputError(path, f"folds[{k}] needs id, s_mm and center") from None
    centerline = d.get("centerline_mm")
    if centerline is not None:
        centerline = np.asarray(centerline, float)
        if centerline.ndim != 2 or centerline.shape[1] != 3 or len(centerline) < 2:
            raise InputError(path, f"centerline_mm must be (K, 3), got shape {centerline.shape}")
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
        try:
            pid, x, y, z, diam = (c.strip() for c in row)
            polyps.append(PolypAnnotation(int(pid), _vec3([float(x), float(y), float(z)], path, f"line {line}"),
                                          float(diam)))
        except ValueError:
            raise InputError(path, f"line {line}: expected polyp_id,x,y,z,diameter_mm as numbers, got {row}") from None
    if not polyps:
        raise InputError(path, "holds no polyp rows")
    _check_unique(polyps, path)
    return Annotations(tuple(polyps), (), None, str(path))


def _check_unique(polyps: list[PolypAnnotation], path: Path) -> None:
    ids = [p.polyp_id for p in polyps]
    if len(set(ids)) != len(ids):
        raise InputError(path, f"polyp ids repeat: {ids}")
    for p in polyps:
        if p.polyp_id < 0 or not p.diameter_mm > 0:
            raise InputError(path, f"polyp {p.polyp_id}: id must be >= 0 and diameter_mm > 0")

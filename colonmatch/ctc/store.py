"""The CTC folder's patch files: ``patches.npz`` and ``patches.csv`` (docs/formats.md)."""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import numpy as np

from colonmatch.ctc.settings import CTCSettings
from colonmatch.errors import InputError

LABELS = ("polyp", "fold", "wall")
CSV_HEADER = "patch_id,cx,cy,cz,nx,ny,nz,n_points,label,polyp_id"
_FIELDS = ("centers_mm", "normals", "labels", "polyp_ids", "offsets", "points_mm", "point_normals",
           "radius_mm", "settings_json")


@dataclasses.dataclass(frozen=True)
class PatchSet:
    """P surface patches in CT physical mm (LPS), points stored as CSR rows.

    Attributes:
        centers_mm: (P, 3) f8 patch centres (for a polyp patch, the annotated point itself).
        normals: (P, 3) f8 unit mean normals, into the lumen.
        labels: (P,) <U8 ``polyp`` / ``fold`` / ``wall``.
        polyp_ids: (P,) i8 the annotated polyp's id, -1 when none.
        offsets: (P + 1,) i8 row ``i`` is ``points_mm[offsets[i]:offsets[i + 1]]``.
        points_mm: (sum, 3) f4 patch points, evenly spaced on the wall.
        all_point_normals: (sum, 3) f4 unit normals of those points, into the lumen (the npz's
            ``point_normals``; the attribute name leaves ``point_normals(i)`` to the method).
        radius_mm: geodesic patch radius.
        settings_json: the CTCSettings the patches were made with, as JSON.
    """

    centers_mm: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    polyp_ids: np.ndarray
    offsets: np.ndarray
    points_mm: np.ndarray
    all_point_normals: np.ndarray
    radius_mm: float
    settings_json: str

    def __len__(self) -> int:
        return len(self.centers_mm)

    def points(self, i: int) -> np.ndarray:
        """(n_i, 3) float32 points of patch ``i``."""
        return self.points_mm[self.offsets[i]:self.offsets[i + 1]]

    def point_normals(self, i: int) -> np.ndarray:
        """(n_i, 3) float32 unit normals of patch ``i``, into the lumen."""
        return self.all_point_normals[self.offsets[i]:self.offsets[i + 1]]

    @property
    def n_points(self) -> np.ndarray:
        """(P,) points per patch."""
        return np.diff(self.offsets)

    @property
    def settings(self) -> CTCSettings:
        """The settings the patches were made with (:func:`settings_json` read back)."""
        from colonmatch.settings import from_json

        return from_json(CTCSettings, self.settings_json, source="patches.npz settings_json")


def settings_json(settings: CTCSettings) -> str:
    """``settings`` as the patch file stores them: one line of JSON, keys sorted."""
    from colonmatch.settings import to_dict

    return json.dumps(to_dict(settings), sort_keys=True)


def write_patches(folder: str | Path, patches: PatchSet) -> None:
    """Write ``patches.npz`` and ``patches.csv`` into ``folder``."""
    folder = Path(folder)
    arrays = {
        "centers_mm": np.asarray(patches.centers_mm, np.float64),
        "normals": np.asarray(patches.normals, np.float64),
        "labels": np.asarray(patches.labels, "<U8"),
        "polyp_ids": np.asarray(patches.polyp_ids, np.int64),
        "offsets": np.asarray(patches.offsets, np.int64),
        "points_mm": np.asarray(patches.points_mm, np.float32),
        "point_normals": np.asarray(patches.all_point_normals, np.float32),
        "radius_mm": np.float64(patches.radius_mm),
        "settings_json": np.str_(patches.settings_json),
    }
    np.savez_compressed(folder / "patches.npz", **arrays)
    lines = [CSV_HEADER]
    for i in range(len(patches)):
        c, n = arrays["centers_mm"][i], arrays["normals"][i]
        lines.append(f"{i},{c[0]:.4f},{c[1]:.4f},{c[2]:.4f},{n[0]:.6f},{n[1]:.6f},{n[2]:.6f},"
                     f"{patches.offsets[i + 1] - patches.offsets[i]},{arrays['labels'][i]},"
                     f"{arrays['polyp_ids'][i]}")
    (folder / "patches.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")


def load_patches(ctc_dir: str | Path) -> PatchSet:
    """Load ``ctc_dir/patches.npz`` (or that file given directly) into a :class:`PatchSet`.

    Raises:
        InputError: naming the folder or file when it is missing, unreadable or inconsistent.
    """
    path = Path(ctc_dir)
    if path.is_dir():
        path = path / "patches.npz"
    elif not path.exists():
        raise InputError(path, "CTC folder not found (make one with `colonmatch ctc`)")
    if not path.is_file():
        raise InputError(path, "no patches.npz here (make one with `colonmatch ctc`)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _FIELDS if k not in z.files]
            if missing:
                raise InputError(path, f"not a patches file: missing {', '.join(missing)}")
            d = {k: z[k] for k in _FIELDS}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(path, f"unreadable patches file ({type(exc).__name__}: {exc})") from None
    ps = PatchSet(
        centers_mm=d["centers_mm"], normals=d["normals"], labels=d["labels"].astype("<U8"),
        polyp_ids=d["polyp_ids"].astype(np.int64), offsets=d["offsets"].astype(np.int64),
        points_mm=d["points_mm"], all_point_normals=d["point_normals"],
        radius_mm=float(d["radius_mm"]), settings_json=str(d["settings_json"]))
    _check(ps, path)
    return ps


def _check(ps: PatchSet, path: Path) -> None:
    P = len(ps.centers_mm)
    ok = (ps.centers_mm.shape == (P, 3) and ps.normals.shape == (P, 3) and ps.labels.shape == (P,)
          and ps.polyp_ids.shape == (P,) and ps.offsets.shape == (P + 1,)
          and ps.points_mm.ndim == 2 and ps.points_mm.shape[1:] == (3,)
          and ps.all_point_normals.shape == ps.points_mm.shape)
    if not ok:
        raise InputError(path, "corrupt patches file: array shapes do not agree")
    if P and (ps.offsets[0] != 0 or ps.offsets[-1] != len(ps.points_mm) or np.any(np.diff(ps.offsets) < 0)):
        raise InputError(path, "corrupt patches file: offsets do not index the points")
    bad = sorted(set(ps.labels.tolist()) - set(LABELS))
    if bad:
        raise InputError(path, f"unknown labels {bad}; valid: {', '.join(LABELS)}")
    for name, a in (("centers_mm", ps.centers_mm), ("normals", ps.normals),
                    ("points_mm", ps.points_mm), ("point_normals", ps.all_point_normals)):
        if a.dtype.kind not in "fiu":
            raise InputError(path, f"corrupt patches file: {name} is {a.dtype}, not numbers")
        finite = np.isfinite(a).all(axis=1)
        if not finite.all():
            raise InputError(path, f"corrupt patches file: {name} row {int(np.argmin(finite))} "
                             f"holds NaN or inf ({int((~finite).sum())} row(s) in all)")
    if not (np.isfinite(ps.radius_mm) and ps.radius_mm > 0):
        raise InputError(path, f"corrupt patches file: radius_mm {ps.radius_mm} is not > 0")

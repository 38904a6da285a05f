"""``ctc.json``: what the CTC stage did, as a typed record that loads back.

Written by :func:`colonmatch.ctc.extract_ctc` into every CTC folder (docs/formats.md) and
read with :func:`load_ctc_record`: the CT's name and grid (the viewer checks a CT against
it), the resolved :class:`CTCSettings`, the lumen, the mesh, the patch counts, where each
annotated polyp landed, and the timings. A record written before a field existed loads with
that field's default (:mod:`colonmatch.settings`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from colonmatch.ctc.settings import CTCSettings
from colonmatch.errors import InputError

RECORD_FILE = "ctc.json"
BUILT_IN = "built-in"       # lumen.mask without a user's mask: the built-in air segmentation


@dataclasses.dataclass(frozen=True)
class CTGrid:
    """The voxel grid the colon was meshed from (CT physical mm, LPS).

    Attributes:
        shape_xyz: (3,) voxels along x, y, z.
        spacing_xyz: (3,) voxel size, mm.
        origin_xyz: (3,) the first voxel's centre, mm.
        direction: (9,) the direction cosines, row-major 3×3.
    """

    shape_xyz: tuple[int, int, int]
    spacing_xyz: tuple[float, float, float]
    origin_xyz: tuple[float, float, float]
    direction: tuple[float, ...]


@dataclasses.dataclass(frozen=True, kw_only=True)
class LumenRecord:
    """Which lumen the wall was meshed around, and what it measured.

    Attributes:
        mask: ``built-in`` (air segmentation) or the mask's file name, never its path.
        label: the label picked from a multi-label mask, or None.
        volume_ml: the lumen's volume.
        air_hu, wall_hu: median HU of its air and of the wall around it.
        internal_air_components: internal air components found (built-in lumen), else None.
        air_components_in_mask: air components inside a user's mask, else None.
    """

    mask: str = BUILT_IN
    label: int | None = None
    volume_ml: float
    air_hu: float
    wall_hu: float
    internal_air_components: int | None = None
    air_components_in_mask: int | None = None


@dataclasses.dataclass(frozen=True)
class MeshRecord:
    """The wall mesh: triangles from marching cubes and after decimation, vertices, area."""

    triangles_marching_cubes: int
    triangles: int
    vertices: int
    area_mm2: float


@dataclasses.dataclass(frozen=True)
class PatchCounts:
    """The patches: how many, their radius, per label, and the points per patch."""

    count: int
    radius_mm: float
    labels: dict[str, int]          # polyp / fold / wall → patches
    points_min: int
    points_median: float
    points_max: int


@dataclasses.dataclass(frozen=True)
class PolypPatch:
    """Where an annotated polyp landed: its patch, and how far the wall is from the annotation
    (the polyp's height for a base centre, about 0 for a point picked on the surface)."""

    polyp_id: int
    patch_id: int
    center_mm: tuple[float, float, float]
    wall_distance_mm: float


@dataclasses.dataclass(frozen=True)
class CTCRecord:
    """``ctc.json``.

    Attributes:
        source: the CT's file or folder name (never its path).
        settings: the settings the patches were made with.
        ct: the CT's grid.
        lumen, mesh, patches: what the steps measured.
        polyps: one per annotated polyp, in patch order.
        timings_s: step (read, segment, surface, patches, write) → seconds.
    """

    source: str
    settings: CTCSettings
    ct: CTGrid
    lumen: LumenRecord
    mesh: MeshRecord
    patches: PatchCounts
    polyps: tuple[PolypPatch, ...] = ()
    timings_s: dict[str, float] = dataclasses.field(default_factory=dict)


def write_ctc_record(folder: str | Path, record: CTCRecord) -> None:
    """``folder/ctc.json`` (the caller makes ``folder`` atomic)."""
    from colonmatch.settings import to_json

    (Path(folder) / RECORD_FILE).write_text(to_json(record), encoding="utf-8")


def load_ctc_record(ctc_dir: str | Path) -> CTCRecord:
    """The :class:`CTCRecord` of a CTC folder (or of its ``ctc.json`` given directly).

    Raises:
        InputError: naming the file when it is missing, not JSON, or not a CTC record (an
            unknown key, a value of the wrong type).
    """
    from colonmatch.settings import read_json

    path = Path(ctc_dir)
    if path.is_dir():
        path = path / RECORD_FILE
    if not path.is_file():
        raise InputError(path, "missing: not a CTC folder (make one with `colonmatch ctc`)")
    return read_json(CTCRecord, path)

"""CT slices through a patch centre: axial, coronal and sagittal planes of the run's CT,
windowed for CT colonography, with the patch and the registered OC points drawn on them.

The CT is read by reference from the run's inputs (``run.json``, or the name ``ctc/ctc.json``
records) through :func:`colonmatch.io.ct.read_ct` (SimpleITK; it checks the file and reads no
patient field). Nothing here writes it anywhere.

Planes are cut in the CT's physical frame (LPS mm, docs/design.md: +x patient left,
+y posterior, +z superior), not along the voxel axes, so a tilted or flipped image still gives
true axial, coronal and sagittal planes. They are oriented as radiologists read them (radiological
convention, :data:`PLANES`):

- axial, seen from the feet: the patient's right on the image left, anterior up;
- coronal, seen from the front: the patient's right on the image left, superior up;
- sagittal, seen from the patient's left: anterior on the image left, superior up.

One pixel grid serves :meth:`CTSlices.render` and :func:`overlay` (:func:`plane_points`,
:func:`project`): pixel (row r, column c) of a ``px``-wide image of ``size_mm`` is the point
``center + (c - px // 2)·pitch·u + (r - px // 2)·pitch·v``, pitch = size_mm / px, with u, v the
plane's column and row directions; the centre itself lies on pixel (px // 2, px // 2).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.ct import GRID_TOLERANCE, CTVolume

__all__ = ["PLANES", "WINDOWS", "CTSlices", "Plane", "Window", "find_ct", "overlay",
           "plane_points", "project", "read_result_ct", "resolve_window"]


@dataclasses.dataclass(frozen=True)
class Plane:
    """An image plane: ``u`` (LPS) runs along the columns (left → right), ``v`` down the rows
    (top → bottom); ``normal`` is what the slab of :func:`overlay` is measured along."""

    name: str
    u: tuple[float, float, float]
    v: tuple[float, float, float]
    normal: tuple[float, float, float]


PLANES: dict[str, Plane] = {
    # Columns run towards the patient's left (+x), rows towards posterior (+y): right on the
    # left, anterior up, as the slice is seen from the feet.
    "axial": Plane("axial", (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    # Rows run inferior (−z): superior up; right on the left, as seen from the front.
    "coronal": Plane("coronal", (1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    # Columns run posterior (+y): anterior on the left, superior up.
    "sagittal": Plane("sagittal", (0.0, 1.0, 0.0), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0)),
}


@dataclasses.dataclass(frozen=True)
class Window:
    """A display window: HU ``level - width/2`` → black (0), ``level + width/2`` → white (255),
    linear between (the DICOM VOI LUT without its ±½ offsets), clipped outside."""

    width_hu: float
    level_hu: float
    name: str = "custom"
    source: str = ""

    def __post_init__(self):
        if not (np.isfinite(self.width_hu) and np.isfinite(self.level_hu) and self.width_hu > 0):
            raise ValueError(f"a window needs a finite width > 0 and a finite level, got "
                             f"W {self.width_hu} L {self.level_hu}")

    def grey(self, hu: np.ndarray) -> np.ndarray:
        """HU (any shape) → uint8 grey of the same shape."""
        t = (np.asarray(hu, np.float32) - np.float32(self.level_hu - self.width_hu / 2)) / np.float32(self.width_hu)
        return np.rint(np.clip(t, 0.0, 1.0) * 255).astype(np.uint8)

    def describe(self) -> str:
        return f"{self.name} W {self.width_hu:g} L {self.level_hu:g}"


# Presets for reading CT colonography in 2D. The wide "lung" type window is the one CTC is read
# with (air against mucosa, folds, polyps); soft tissue to characterise a finding (fat in a
# lipoma, tagged stool); bone for dense tagging.
_KELMAC = ("CTC 2D reading: lung window W/L 1500/-200 and soft-tissue window W/L 400/100 "
           "(kelmacmedical.us/virtual-colonoscopy/reading-the-data-sets.html)")
_SLATER = ("Slater et al., Radiology 2006;240:101-109, viewing windows for polyp conspicuity "
           "and measurement: lung L -500 W 1500, bone L 500 W 2500, abdomen L 40 W 400")
WINDOWS: dict[str, Window] = {
    "ctc": Window(1500.0, -200.0, "ctc", _KELMAC),
    "lung": Window(1500.0, -500.0, "lung", _SLATER),
    "soft-tissue": Window(400.0, 40.0, "soft-tissue", _SLATER),
    "bone": Window(2500.0, 500.0, "bone", _SLATER),
}


def resolve_window(window: str | tuple[float, float] | Window) -> Window:
    """A preset name of :data:`WINDOWS`, a custom ``(width_hu, level_hu)``, or a Window."""
    if isinstance(window, Window):
        return window
    if isinstance(window, str):
        if window not in WINDOWS:
            raise ValueError(f"unknown window {window!r}; valid: {', '.join(WINDOWS)} or a "
                             "(width_hu, level_hu) pair")
        return WINDOWS[window]
    try:
        width, level = (float(v) for v in window)
    except (TypeError, ValueError):
        raise ValueError(f"a window is a preset ({', '.join(WINDOWS)}) or a (width_hu, "
                         f"level_hu) pair, got {window!r}") from None
    return Window(width, level)


# ----- the pixel grid -----

def _pitch(size_mm: float, px: int) -> float:
    if not (np.isfinite(size_mm) and size_mm > 0) or int(px) != px or px < 2:
        raise ValueError(f"slices need size_mm > 0 and px ≥ 2 pixels, got {size_mm}, {px}")
    return float(size_mm) / int(px)


def plane_points(plane: Plane | str, center_mm: np.ndarray, *, size_mm: float = 80.0,
                 px: int = 256) -> np.ndarray:
    """(px, px, 3) LPS mm of every pixel of ``plane`` around ``center_mm`` (module grid rule)."""
    plane = PLANES[plane] if isinstance(plane, str) else plane
    pitch = _pitch(size_mm, px)
    steps = (np.arange(px) - px // 2) * pitch
    u, v = np.asarray(plane.u, float), np.asarray(plane.v, float)
    return (np.asarray(center_mm, float)[None, None, :] + steps[None, :, None] * u
            + steps[:, None, None] * v)


def project(points_mm: np.ndarray, plane: Plane | str, center_mm: np.ndarray, *,
            size_mm: float = 80.0, px: int = 256) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where (N, 3) LPS mm points fall on ``plane``'s image: the inverse of :func:`plane_points`.

    Returns:
        rows, cols: (N,) float pixel coordinates (pixel centres at integers; may lie outside).
        off_mm: (N,) signed distance from the plane along its normal.
    """
    plane = PLANES[plane] if isinstance(plane, str) else plane
    pitch = _pitch(size_mm, px)
    d = np.asarray(points_mm, float).reshape(-1, 3) - np.asarray(center_mm, float)
    return (px // 2 + d @ np.asarray(plane.v) / pitch, px // 2 + d @ np.asarray(plane.u) / pitch,
            d @ np.asarray(plane.normal))


# ----- rendering -----

class CTSlices:
    """The three orthogonal slices of one CT, resampled on demand.

    Args:
        ct: the volume (kept by reference, not copied).
        outside_hu: what a pixel outside the scanned volume shows (air: black in the CTC window).
    """

    def __init__(self, ct: CTVolume, *, outside_hu: float = -1024.0):
        self.ct = ct
        self.outside_hu = float(outside_hu)

    def sample_hu(self, center_mm: np.ndarray, *, size_mm: float = 80.0,
                  px: int = 256) -> dict[str, np.ndarray]:
        """plane name → (px, px) float32 HU, trilinear between voxel centres."""
        from scipy.ndimage import map_coordinates

        center_mm = np.asarray(center_mm, float).reshape(3)
        if not np.isfinite(center_mm).all():
            raise ValueError(f"slice centre must be finite, got {center_mm}")
        pitch = _pitch(size_mm, px)
        steps = (np.arange(px) - px // 2) * pitch
        shape = np.array(self.ct.hu_zyx.shape)[:, None, None]
        kji = {}
        for name, plane in PLANES.items():
            # plane_points' grid in continuous voxel index, (k, j, i) as hu_zyx is indexed:
            # the map is affine, so the centre and one step along u and v give every pixel
            # (no (px², 3) matrix product: a small GEMM on a busy BLAS pool took 40 ms).
            o, ou, ov = self.ct.physical_to_index(
                np.stack([center_mm, center_mm + plane.u, center_mm + plane.v]))[:, ::-1]
            kji[name] = (o[:, None, None] + (ou - o)[:, None, None] * steps[None, None, :]
                         + (ov - o)[:, None, None] * steps[None, :, None])
        # Sample from the block of voxels the three planes pass through, copied once: a plane
        # across the slices of a whole CT strides through hundreds of MB. An affine image of a
        # square has its extremes at the corners.
        corners = np.concatenate([c[:, [0, 0, -1, -1], [0, -1, 0, -1]] for c in kji.values()], 1)
        lo = np.clip(np.floor(corners.min(1)).astype(int), 0, shape[:, 0, 0] - 1)
        hi = np.clip(np.ceil(corners.max(1)).astype(int), 0, shape[:, 0, 0] - 1)
        block = np.ascontiguousarray(self.ct.hu_zyx[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1,
                                                    lo[2]:hi[2] + 1])
        out = {}
        for name, idx in kji.items():
            # Outside the volume (beyond its outermost voxel centres) is outside_hu; within,
            # trilinear: every such sample lies inside the block.
            inside = np.all((idx >= 0) & (idx <= shape - 1), axis=0)
            hu = np.full((px, px), self.outside_hu, np.float32)
            if inside.any():
                hu[inside] = map_coordinates(block, idx[:, inside] - lo[:, None], order=1,
                                             mode="nearest", output=np.float32, prefilter=False)
            out[name] = hu
        return out

    def render(self, center_mm: np.ndarray, *, window: str | tuple[float, float] | Window = "ctc",
               size_mm: float = 80.0, px: int = 256) -> dict[str, np.ndarray]:
        """The axial, coronal and sagittal planes through ``center_mm`` (LPS mm), windowed.

        Args:
            window: a preset of :data:`WINDOWS` (``ctc``, ``lung``, ``soft-tissue``, ``bone``)
                or a custom ``(width_hu, level_hu)``.
            size_mm: the side of the square each image covers.
            px: the side in pixels.

        Returns:
            ``axial``, ``coronal``, ``sagittal`` → (px, px, 3) uint8 grey images in the
            radiological convention: axial with the patient's right on the image left and
            anterior up; coronal right on the left, superior up; sagittal anterior on the
            left, superior up. Pixel (px // 2, px // 2) is ``center_mm``; one pixel is
            size_mm / px (:func:`plane_points`).
        """
        win = resolve_window(window)
        return {name: np.repeat(win.grey(hu)[..., None], 3, axis=2)
                for name, hu in self.sample_hu(center_mm, size_mm=size_mm, px=px).items()}


# ----- overlays -----

OUTLINE_RGB = (255, 210, 0)     # the patch: amber
POINTS_RGB = (255, 64, 200)     # the registered OC points: magenta
CROSS_RGB = (0, 220, 90)
BAR_RGB = (255, 255, 255)


def overlay(images: dict[str, np.ndarray], center_mm: np.ndarray, *,
            outline_mm: np.ndarray | None = None, points_mm: np.ndarray | None = None,
            point_colors: np.ndarray | None = None, size_mm: float = 80.0, slab_mm: float = 1.5,
            hull: bool = False, dot_px: int = 1, crosshair: bool = True, scale_bar: bool = True,
            outline_rgb=OUTLINE_RGB, points_rgb=POINTS_RGB) -> dict[str, np.ndarray]:
    """Copies of :meth:`CTSlices.render`'s images with the patch and the OC points drawn on.

    Each point is projected with :func:`project`, the render's own grid, so a point at a
    voxel lands on the pixel that shows it. Only points within ``slab_mm`` of a plane are
    drawn on it: the patch's as the curve where the plane cuts the wall.

    Args:
        images: plane name → (px, px, 3) uint8, as ``render`` returned them.
        center_mm: the centre they were rendered around; ``size_mm`` the same as there.
        outline_mm: (K, 3) the patch's points (LPS mm), drawn in ``outline_rgb``.
        points_mm: (M, 3) the registered OC points (LPS mm), in ``points_rgb`` or
            ``point_colors`` ((M, 3) uint8 each, e.g. their residual colours).
        slab_mm: half-thickness of the slab around each plane whose points are drawn.
        hull: also draw the convex hull of every patch point projected on the plane (the
            patch's footprint), as a thin line.
        dot_px: a point is a (2·dot_px + 1)² square.
        crosshair: short arms around the centre pixel, leaving it visible.
        scale_bar: a 10 mm bar with end ticks at the bottom left.
    """
    out = {}
    for name, image in images.items():
        img = np.array(image, np.uint8, copy=True)
        px = img.shape[1]
        if img.ndim != 3 or img.shape[:2] != (px, px) or img.shape[2] != 3:
            raise ValueError(f"{name}: expected a (px, px, 3) image, got shape {img.shape}")
        plane = PLANES[name]
        pitch = _pitch(size_mm, px)
        if crosshair:
            _crosshair(img, px // 2, px // 2, CROSS_RGB)
        if outline_mm is not None and len(outline_mm):
            r, c, off = project(outline_mm, plane, center_mm, size_mm=size_mm, px=px)
            if hull:
                _hull(img, r, c, outline_rgb)
            near = np.abs(off) <= slab_mm
            _dots(img, r[near], c[near], outline_rgb, dot_px)
        if points_mm is not None and len(points_mm):
            r, c, off = project(points_mm, plane, center_mm, size_mm=size_mm, px=px)
            near = np.abs(off) <= slab_mm
            colors = (np.broadcast_to(np.asarray(points_rgb, np.uint8), (len(r), 3))
                      if point_colors is None else np.asarray(point_colors, np.uint8))
            _dots(img, r[near], c[near], colors[near], dot_px)
        if scale_bar:
            _scale_bar(img, 10.0 / pitch, BAR_RGB)
        out[name] = img
    return out


def _dots(img: np.ndarray, rows: np.ndarray, cols: np.ndarray, rgb, radius: int) -> None:
    n = img.shape[0]
    if len(rows) == 0:
        return
    rr, cc = np.floor(rows + 0.5).astype(np.int64), np.floor(cols + 0.5).astype(np.int64)
    colors = np.broadcast_to(np.asarray(rgb, np.uint8), (len(rr), 3))
    d = np.arange(-radius, radius + 1)
    R = (rr[:, None, None] + d[None, :, None]).repeat(len(d), 2).reshape(len(rr), -1)
    C = (cc[:, None, None] + d[None, None, :]).repeat(len(d), 1).reshape(len(rr), -1)
    inside = (R >= 0) & (R < n) & (C >= 0) & (C < n)
    img[R[inside], C[inside]] = np.repeat(colors[:, None, :], R.shape[1], 1)[inside]


def _crosshair(img: np.ndarray, r: int, c: int, rgb, *, gap: int = 3, arm: int = 12) -> None:
    n = img.shape[0]
    for a, b in ((r - gap - arm, r - gap), (r + gap + 1, r + gap + arm + 1)):
        img[max(a, 0):min(b, n), c] = rgb
    for a, b in ((c - gap - arm, c - gap), (c + gap + 1, c + gap + arm + 1)):
        img[r, max(a, 0):min(b, n)] = rgb


def _scale_bar(img: np.ndarray, length_px: float, rgb, *, margin: int = 8) -> None:
    n = img.shape[0]
    L = int(round(length_px))
    if L < 2 or L > n - 2 * margin:
        return                  # a 1 cm bar does not fit (or is not visible) at this zoom
    r = n - margin
    img[r - 1:r + 1, margin:margin + L + 1] = rgb
    for c in (margin, margin + L):
        img[r - 5:r + 1, c] = rgb


def _hull(img: np.ndarray, rows: np.ndarray, cols: np.ndarray, rgb) -> None:
    from scipy.spatial import ConvexHull, QhullError

    xy = np.column_stack([cols, rows])
    try:
        ring = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):        # fewer than 3 points, or all on a line
        return
    for a, b in zip(ring, np.roll(ring, -1, 0), strict=True):
        t = np.linspace(0.0, 1.0, int(2 * np.abs(b - a).max()) + 2)
        p = a[None] + t[:, None] * (b - a)[None]
        _dots(img, p[:, 1], p[:, 0], rgb, 0)


# ----- the run's CT -----

def find_ct(result, *, notes: list[str] | None = None) -> tuple[Path, str | None] | None:
    """The run's CT and its DICOM series (None: the only one, or a single file), by reference
    (:meth:`colonmatch.run.folders.ResultFolder.ct`): only a CT the viewer may read.

    Args:
        result: the result folder (or its score folder), a ``ResultFolder`` or a ``ResultData``.
        notes: where the reason goes when no CT is found (the viewer's Notes); it names inputs
            as the run's records do, never by an absolute path.

    Returns:
        (path, series), or None when the CT cannot be found (never an exception: the CT is an
        optional input of the viewer).
    """
    from colonmatch.viewer.data import result_folder

    try:
        folder = result_folder(result)
    except InputError as exc:
        if notes is not None:
            notes.append(f"no CT slices: {exc.problem}")
        return None
    return folder.ct(notes)


def read_result_ct(result, *, notes: list[str] | None = None) -> CTVolume | None:
    """The run's CT read (:func:`find_ct`, then :func:`colonmatch.io.ct.read_ct`), or None with
    the reason in ``notes``: not found, unreadable, or not on the grid ``ctc/ctc.json`` says
    the colon was meshed from (another scan or series: the slices would not show the patch)."""
    from colonmatch.io.ct import read_ct
    from colonmatch.viewer.data import result_folder

    found = find_ct(result, notes=notes)
    if found is None:
        return None
    path, series = found
    try:
        ct = read_ct(path, series=series)
    except InputError as exc:
        if notes is not None:
            # Some problems name the folder (a --series that names none): by its name only.
            problem = exc.problem.replace(str(path), path.name)
            notes.append(f"no CT slices: {path.name}: {problem}")
        return None
    record = result_folder(result).ctc_record()
    problem = None if record is None else _grid_mismatch(ct, record.ct)
    if problem:
        if notes is not None:
            notes.append(f"no CT slices: {path.name} is not the CT the colon was meshed from "
                         f"({problem})")
        return None
    return ct


def _grid_mismatch(ct: CTVolume, grid) -> str | None:
    """How ``ct``'s grid differs from ``grid`` (ctc.json's :class:`colonmatch.ctc.record.CTGrid`;
    tolerances of :data:`colonmatch.io.ct.GRID_TOLERANCE`); None when it agrees."""
    shape = tuple(int(v) for v in grid.shape_xyz)
    spacing, origin = np.array(grid.spacing_xyz, float), np.array(grid.origin_xyz, float)
    direction = np.array(grid.direction, float).reshape(3, 3)
    if shape != tuple(ct.shape_xyz):
        return f"size {'x'.join(map(str, ct.shape_xyz))}, the colon's CT {'x'.join(map(str, shape))}"
    if np.any(np.abs(ct.spacing_xyz - spacing) > GRID_TOLERANCE["spacing"] * spacing):
        return "another voxel spacing"
    if np.max(np.abs(ct.origin_xyz - origin)) > GRID_TOLERANCE["origin"] * spacing.min():
        return "another origin"
    if np.max(np.abs(ct.direction - direction)) > GRID_TOLERANCE["direction"]:
        return "another orientation"
    return None

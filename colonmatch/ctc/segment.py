"""Lumen segmentation: the air-distended colon, apart from outside air and other gas.

Air is ``hu < air_threshold_hu``. Air that reaches the sides of the image (array axes y and x)
is outside the body; this is the body mask, and it lets a colon cut by the first or last
slice still count as inside. The colon is the largest remaining air component, or the one
holding the seed point. Only its bounding box (plus a margin) is kept, so that the later
stages work on a fraction of a 512 x 512 x 400 scan.

A lumen mask given by the user (:func:`lumen_from_mask`: TotalSegmentator's colon, a label
drawn in Slicer) replaces the choice of component, not the wall: the lumen is the air inside
the mask, grown through air by up to ``MASK_GROW_VOXELS`` (a mask drawn a little inside the
wall still reaches it), and the surface stage meshes the HU at the half-way level around it
as for the built-in lumen. A mask that covers the wall as well (an organ mask) therefore
gives the mucosal surface, not the mask's own boundary; the mask's exact position does not
move the wall.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage

from colonmatch.ctc.settings import CTCSettings
from colonmatch.errors import InputError
from colonmatch.io.ct import CTVolume

# Voxels kept around the colon's box: the half-way iso-surface lies about one voxel outside
# the -800 HU mask at CT blur; three leave room for marching cubes' neighbourhood.
MARGIN_VOXELS = 3
# The smallest CT a colon can be meshed from, along every image axis. A distended colon is
# 2.5-6 cm across (the sigmoid is the narrowest) and a CT colonography covers 30-50 cm in
# 300-600 slices; a slab under 20 mm, or under 8 voxels (the marching-cubes margin on both
# sides and a lumen between), cuts the colon's wall off above and below and gives patches on
# a sliver of wall (2 slices: 370 patches on 8 cm^2).
MIN_EXTENT_MM = 20.0
MIN_VOXELS_PER_AXIS = 8
# A user's mask's air grows through air by this many voxels: enough for a mask drawn up to two
# voxels inside the wall, too few to leak far into gas the mask leaves out (the next loop).
MASK_GROW_VOXELS = 2


@dataclasses.dataclass(frozen=True)
class Lumen:
    """The colon lumen inside the box ``box_zyx`` of the CT array.

    Attributes:
        box_zyx: slices (z, y, x) of the CT array the masks cover.
        mask_zyx: (Z, Y, X) bool, the colon's air at the air threshold, enclosed holes filled.
        region_zyx: (Z, Y, X) bool, ``mask_zyx`` dilated by ``MARGIN_VOXELS``: where its wall is.
        volume_ml: lumen volume at the surface level (mask grown by its partial-volume rim).
        air_hu, wall_hu: median HU inside the lumen and in the rim just outside the surface.
        n_air_components: internal air components found (the colon is one of them); with a
            user's mask, the separate air pieces inside it.
    """

    box_zyx: tuple[slice, slice, slice]
    mask_zyx: np.ndarray
    region_zyx: np.ndarray
    volume_ml: float
    air_hu: float
    wall_hu: float
    n_air_components: int


def check_hu(ct: CTVolume, source: str) -> tuple[float, float]:
    """Raise unless the image looks like CT in Hounsfield units; returns (min, max) HU."""
    hu = ct.hu_zyx
    if hu.ndim != 3 or min(hu.shape) < 2:
        raise InputError(source, f"image is empty or 2D (array shape z,y,x = {hu.shape})")
    lo, hi = float(np.min(hu)), float(np.max(hu))
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise InputError(source, "image holds NaN or infinite values: not a CT")
    if hi - lo < 200.0:
        raise InputError(source, f"image is nearly constant ({lo:g} to {hi:g}): not a CT")
    if lo > -500.0 or lo < -40000.0 or hi > 40000.0:
        raise InputError(source, f"values {lo:g} to {hi:g} are not a plausible Hounsfield range "
                         "(a CT has air near -1000 HU): not a CT, or not rescaled to HU")
    check_extent(ct, source)
    return lo, hi


def check_extent(ct: CTVolume, source: str) -> None:
    """Raise unless ``ct`` spans at least :data:`MIN_EXTENT_MM` and :data:`MIN_VOXELS_PER_AXIS`
    along each image axis: room for a colon segment and its wall."""
    shape_xyz = np.array(ct.shape_xyz)
    extent_mm = shape_xyz * np.asarray(ct.spacing_xyz, float)
    small = (extent_mm < MIN_EXTENT_MM) | (shape_xyz < MIN_VOXELS_PER_AXIS)
    if small.any():
        axis = "xyz"[int(np.argmax(small))]
        raise InputError(source, f"too small to hold a colon: {'x'.join(map(str, shape_xyz))} voxels, "
                         f"{' x '.join(f'{v:.1f}' for v in extent_mm)} mm; along {axis} it spans "
                         f"{shape_xyz['xyz'.index(axis)]} voxels, {extent_mm['xyz'.index(axis)]:.1f} mm "
                         f"(a CT colonography spans at least {MIN_EXTENT_MM:g} mm and "
                         f"{MIN_VOXELS_PER_AXIS} voxels along every axis, usually 300 mm or more)")


def segment_lumen(ct: CTVolume, *, settings: CTCSettings = CTCSettings(),
                  seed_point_mm: np.ndarray | None = None, source: str = "CT") -> Lumen:
    """Segment the colon lumen of ``ct``; raise :class:`InputError` naming ``source`` when none."""
    check_hu(ct, source)
    hu = ct.hu_zyx
    air = hu < settings.air_threshold_hu
    if not air.any():
        raise InputError(source, f"no air lumen: no voxel below {settings.air_threshold_hu:g} HU")
    labels, n = ndimage.label(air)
    del air
    # Air touching the y or x sides of the image is outside the body.
    sides = np.concatenate([labels[:, 0, :].ravel(), labels[:, -1, :].ravel(),
                            labels[:, :, 0].ravel(), labels[:, :, -1].ravel()])
    outside = np.zeros(n + 1, bool)
    outside[np.unique(sides)] = True
    outside[0] = True
    # ndimage.histogram counts int32 labels in place; np.bincount would first copy them to int64.
    sizes = np.concatenate([[0], ndimage.histogram(labels, 1, n, n)]).astype(np.int64)
    voxel_ml = float(np.prod(ct.spacing_xyz)) / 1000.0
    n_internal = int(np.count_nonzero(~outside))
    if seed_point_mm is not None:
        k = _label_at_seed(ct, labels, np.asarray(seed_point_mm, float), source)
    else:
        if n_internal == 0:
            raise InputError(source, "no air lumen: all air lies outside the body "
                             "(give --seed-point inside the colon if the colon is open to it)")
        k = int(np.argmax(np.where(outside, -1, sizes)))
    if sizes[k] * voxel_ml < settings.min_lumen_ml:
        raise InputError(source, f"no air lumen: the colon candidate holds {sizes[k] * voxel_ml:.2f} ml "
                         f"of air (< {settings.min_lumen_ml:g} ml)")
    box = _box(ndimage.find_objects(labels, max_label=k)[k - 1], labels.shape)
    mask = labels[box] == k
    del labels
    return _lumen(ct, box, mask, settings, n_internal)


def lumen_from_mask(ct: CTVolume, mask_zyx: np.ndarray, *, settings: CTCSettings = CTCSettings(),
                    source: str = "lumen mask") -> Lumen:
    """The lumen as the air inside a user's mask (module docstring); InputError naming ``source``.

    Args:
        mask_zyx: (Z, Y, X) bool on ``ct``'s grid, True in the colon (lumen, or lumen and wall).
    """
    check_hu(ct, source)
    mask_zyx = np.asarray(mask_zyx, bool)
    if mask_zyx.shape != ct.hu_zyx.shape:
        raise InputError(source, f"mask shape (z,y,x) {mask_zyx.shape} is not the CT's {ct.hu_zyx.shape}")
    air = ct.hu_zyx < settings.air_threshold_hu
    seed = mask_zyx & air
    if not seed.any():
        raise InputError(source, f"no air inside the lumen mask (no voxel below {settings.air_threshold_hu:g} "
                         "HU where it is set): not a gas-filled colon, or the wrong --lumen-label")
    grow = MARGIN_VOXELS + MASK_GROW_VOXELS
    outer = tuple(slice(max(s.start - grow, 0), min(s.stop + grow, n))
                  for s, n in zip(ndimage.find_objects(seed.view(np.uint8))[0], seed.shape, strict=True))
    grown = ndimage.binary_dilation(seed[outer], iterations=MASK_GROW_VOXELS, mask=air[outer])
    del air, seed
    inner = _box(ndimage.find_objects(grown.view(np.uint8))[0], grown.shape)
    box = tuple(slice(o.start + i.start, o.start + i.stop) for o, i in zip(outer, inner, strict=True))
    mask = grown[inner]
    n_pieces = int(ndimage.label(mask)[1])
    voxel_ml = float(np.prod(ct.spacing_xyz)) / 1000.0
    if np.count_nonzero(mask) * voxel_ml < settings.min_lumen_ml:
        raise InputError(source, f"the lumen mask holds {np.count_nonzero(mask) * voxel_ml:.2f} ml of air "
                         f"(< {settings.min_lumen_ml:g} ml): not a distended colon")
    return _lumen(ct, box, mask, settings, n_pieces)


def _lumen(ct: CTVolume, box: tuple[slice, slice, slice], mask: np.ndarray, settings: CTCSettings,
           n_air_components: int) -> Lumen:
    """The :class:`Lumen` of the air ``mask`` inside ``box``: holes filled, region, volume, HU."""
    mask = _fill_holes(mask)
    hu_box = ct.hu_zyx[box]
    rim = ndimage.binary_dilation(mask)
    region = ndimage.binary_dilation(rim, iterations=MARGIN_VOXELS - 1)
    # Partial-volume voxels below the surface level belong to the lumen's volume.
    lumen_voxels = np.count_nonzero(mask | (rim & (hu_box < settings.surface_level_hu)))
    shell = region & ~rim
    wall_hu = float(np.median(hu_box[shell])) if shell.any() else float("nan")
    voxel_ml = float(np.prod(ct.spacing_xyz)) / 1000.0
    return Lumen(box_zyx=box, mask_zyx=mask, region_zyx=region, volume_ml=lumen_voxels * voxel_ml,
                 air_hu=float(np.median(hu_box[mask])), wall_hu=wall_hu, n_air_components=n_air_components)


def _label_at_seed(ct: CTVolume, labels: np.ndarray, seed_mm: np.ndarray, source: str) -> int:
    if seed_mm.shape != (3,) or not np.all(np.isfinite(seed_mm)):
        raise InputError("--seed-point", f"expected three finite numbers X Y Z in mm, got {seed_mm}")
    ijk = np.rint(ct.physical_to_index(seed_mm[None])[0]).astype(int)
    shape_xyz = np.array(labels.shape[::-1])
    if np.any(ijk < 0) or np.any(ijk >= shape_xyz):
        lo = ct.index_to_physical(np.zeros((1, 3)))[0]
        hi = ct.index_to_physical((shape_xyz - 1)[None].astype(float))[0]
        raise InputError("--seed-point", f"{np.round(seed_mm, 1).tolist()} mm lies outside the CT volume "
                         f"{source} (corners {np.round(lo, 1).tolist()} and {np.round(hi, 1).tolist()} mm)")
    # The seed may sit a voxel or two into the wall: take the air nearest to it.
    i, j, k = ijk
    win = labels[max(k - 2, 0):k + 3, max(j - 2, 0):j + 3, max(i - 2, 0):i + 3]
    found = win[win > 0]
    if found.size == 0:
        raise InputError("--seed-point", f"{np.round(seed_mm, 1).tolist()} mm is not in air in {source} "
                         f"({float(ct.hu_zyx[k, j, i]):.0f} HU there)")
    return int(np.bincount(found).argmax())


def _box(sl: tuple[slice, ...], shape: tuple[int, ...]) -> tuple[slice, slice, slice]:
    return tuple(slice(max(s.start - MARGIN_VOXELS, 0), min(s.stop + MARGIN_VOXELS, n))
                 for s, n in zip(sl, shape, strict=True))


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """Fill tissue enclosed by the lumen (noise specks, floating stool); one labelling pass."""
    background, n = ndimage.label(~mask)
    if n <= 1:
        return mask
    faces = np.concatenate([background[[0, -1]].ravel(), background[:, [0, -1]].ravel(),
                            background[:, :, [0, -1]].ravel()])
    keep = np.zeros(n + 1, bool)
    keep[np.unique(faces)] = True
    keep[0] = True
    return mask | ~keep[background]

"""CT volumes through SimpleITK, with their physical frame kept exactly (LPS, mm).

Only the voxel array and its geometry leave this module: DICOM patient fields are never read
into the returned object, so they cannot reach an output or a log. Which series of a DICOM
folder is read is :mod:`colonmatch.io.dicom`'s; the header and length checks made before
any voxel is read are :mod:`colonmatch.io.ct_integrity`'s.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.ct_integrity import check_complete, check_geometry, check_size, checked_header
from colonmatch.io.dicom import read_series, write_series

CT_SUFFIXES = (".nii", ".nii.gz", ".mha", ".mhd", ".nrrd")


@dataclasses.dataclass(frozen=True)
class CTVolume:
    """A CT image: ``hu_zyx`` is the voxel array as SimpleITK gives it, (z, y, x).

    ``spacing_xyz``, ``origin_xyz`` and ``direction`` (3x3, columns are the image axes in LPS)
    are in SimpleITK's (x, y, z) order. Physical point of index (i, j, k) = origin + direction
    @ (spacing * (i, j, k)), with i along x.
    """

    hu_zyx: np.ndarray
    spacing_xyz: np.ndarray
    origin_xyz: np.ndarray
    direction: np.ndarray

    def index_to_physical(self, ijk: np.ndarray) -> np.ndarray:
        """(N, 3) continuous indices in (x, y, z) order to (N, 3) physical mm."""
        return self.origin_xyz + (np.asarray(ijk, float) * self.spacing_xyz) @ self.direction.T

    def physical_to_index(self, points_mm: np.ndarray) -> np.ndarray:
        """(N, 3) physical mm to (N, 3) continuous indices in (x, y, z) order."""
        return (np.asarray(points_mm, float) - self.origin_xyz) @ np.linalg.inv(self.direction).T / self.spacing_xyz

    @property
    def shape_xyz(self) -> tuple[int, int, int]:
        z, y, x = self.hu_zyx.shape
        return (x, y, z)


def is_ct_file(path: Path) -> bool:
    """``path`` names a CT image file by its suffix (:data:`CT_SUFFIXES`)."""
    name = path.name.lower()
    return any(name.endswith(s) for s in CT_SUFFIXES)


def read_ct(path: str | Path, series: str | None = None) -> CTVolume:
    """Read a DICOM series folder or a NIfTI/MHA/MHD/NRRD file into HU, in physical mm.

    The whole input is checked before it is used: geometry (spacing within
    :data:`colonmatch.io.ct_integrity.SPACING_MM`, at most
    :data:`colonmatch.io.ct_integrity.MAX_VOXELS` voxels) from the header before the voxels
    are read, the file's length against what the header describes (SimpleITK zero-fills a
    truncated NIfTI), evenly spaced DICOM slices, and finite HU.

    Args:
        series: a DICOM folder's series (:func:`colonmatch.io.dicom.choose_series`): needed
            when it holds several.

    Raises:
        InputError: naming the file and what is wrong with it.
    """
    import SimpleITK as sitk

    path = Path(path)
    if not path.exists():
        raise InputError(path, "CT not found")
    if series is not None and not path.is_dir():
        raise InputError("--series", f"{path} is a single image, not a DICOM folder")
    if not path.is_dir():
        check_regular(path, "CT")
    try:
        if path.is_dir():
            image = read_series(path, series)
        elif is_ct_file(path):
            checked_header(path, "scalar image")
            check_complete(path)
            image = sitk.ReadImage(str(path))
        else:
            raise InputError(path, f"not a CT file; give a DICOM folder or one of {', '.join(CT_SUFFIXES)}")
    except RuntimeError as exc:
        raise InputError(path, f"cannot read CT ({_reason(exc, path)})") from None
    if image.GetDimension() != 3 or image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError(path, f"expected a 3D scalar image, got {image.GetDimension()}D "
                         f"with {image.GetNumberOfComponentsPerPixel()} component(s)")
    hu = sitk.GetArrayFromImage(image).astype(np.float32, copy=False)
    return check_ct(CTVolume(
        hu_zyx=hu,
        spacing_xyz=np.array(image.GetSpacing(), float),
        origin_xyz=np.array(image.GetOrigin(), float),
        direction=np.array(image.GetDirection(), float).reshape(3, 3),
    ), source=path)


def check_regular(path: Path, what: str) -> None:
    """InputError unless ``path`` is a regular file (a FIFO or a device would block the reader
    or feed it without end) holding something."""
    if not path.is_file():
        raise InputError(path, f"not a regular file (a pipe, socket or device?): a {what} is an "
                         "image file or a DICOM folder")
    if path.stat().st_size == 0:
        raise InputError(path, f"the file is empty (0 bytes): not a {what}")


def _reason(exc: RuntimeError, path: Path) -> str:
    """SimpleITK's complaint in a few words, without the path it repeats."""
    text = str(exc).strip()
    last = text.splitlines()[-1] if text else "unreadable"
    if "Unable to determine ImageIO reader" in last:
        suffix = next((x for x in CT_SUFFIXES if path.name.lower().endswith(x)), path.suffix)
        return f"no image reader recognises it: damaged, or not the format its name {suffix} says"
    return last.replace(str(path), path.name)


def check_ct(ct: CTVolume, *, source: str | Path = "CT volume") -> CTVolume:
    """``ct`` itself when its shape, geometry and HU are usable, else InputError naming ``source``."""
    hu = np.asarray(ct.hu_zyx)
    if hu.ndim != 3:
        raise InputError(source, f"expected a 3D image, got shape {hu.shape}")
    check_size(source, ct.shape_xyz)
    check_geometry(source, ct.spacing_xyz, ct.origin_xyz, np.ravel(ct.direction))
    # One pass, no mask: a float64 sum of finite float32 values cannot overflow, and any NaN
    # or inf makes it non-finite.
    if hu.dtype.kind == "f" and not np.isfinite(hu.sum(dtype=np.float64)):
        bad = hu.size - int(np.count_nonzero(np.isfinite(hu)))
        raise InputError(source, f"{bad} voxel(s) NaN or infinite: not Hounsfield units")
    return ct


# How far a mask's grid may stray from the CT's and still be the same grid: NIfTI keeps its
# geometry in float32 (about 1e-7 relative), and converters round differently (dcm2niix,
# nibabel, ITK); a real mismatch (another scan, a resampled mask) is millimetres or a voxel.
GRID_TOLERANCE = {"spacing": 1e-3, "origin": 0.01, "direction": 1e-3}   # relative, x spacing, abs


def read_mask(path: str | Path, like: CTVolume, *, label: int | None = None) -> np.ndarray:
    """A label image on ``like``'s grid as a (z, y, x) bool array: non-zero, or ``== label``.

    The grid must be the CT's: the same size, and spacing, origin and direction within
    :data:`GRID_TOLERANCE` (relative spacing; origin in units of the smallest spacing; direction
    cosines absolute). Nothing is resampled: a mask on another grid is an error.

    Raises:
        InputError: naming the file and what is wrong (not found, not an image, another grid,
            not a label image, several labels and no ``label``: :func:`mask_from_labels`).
    """
    import SimpleITK as sitk

    path = Path(path)
    if not path.exists():
        raise InputError(path, "lumen mask not found")
    if path.is_dir():
        raise InputError(path, "a lumen mask is one image file, not a folder")
    check_regular(path, "lumen mask")
    if not is_ct_file(path):
        raise InputError(path, f"a lumen mask must be one of {', '.join(CT_SUFFIXES)}")
    try:
        info = checked_header(path, "label image")
        _check_grid(path, info, like)
        check_complete(path, "labels")
        labels = sitk.GetArrayFromImage(sitk.ReadImage(str(path)))
    except RuntimeError as exc:
        raise InputError(path, f"cannot read the lumen mask ({_reason(exc, path)})") from None
    return mask_from_labels(labels, label=label, source=path)


# A label image holds a few labels (TotalSegmentator: 117, FreeSurfer's aseg: about 40, of
# codes up to a few thousand); a CT or a probability map saved as a mask holds thousands of
# distinct values. Above either bound it is an intensity image, not labels.
MAX_LABELS = 1000
MAX_LABEL_VALUE = 65535


def mask_from_labels(labels: np.ndarray, *, label: int | None = None,
                     source: str | Path = "lumen mask") -> np.ndarray:
    """(Z, Y, X) bool: the voxels of a label image that are non-zero, or ``== label``.

    Only a label image is taken: whole, non-negative values (at most :data:`MAX_LABEL_VALUE`,
    at most :data:`MAX_LABELS` of them), and one non-zero label unless ``label`` names one.
    Anything else (a probability map, the CT itself, a multi-label segmentation) would count
    every non-zero voxel as lumen without a word.

    Raises:
        InputError: naming ``source``, the problem and (for several labels) the labels found.
    """
    labels = np.asarray(labels)
    if labels.dtype == bool:
        counts = np.array([labels.size - int(np.count_nonzero(labels)), int(np.count_nonzero(labels))])
    else:
        counts = _label_counts(labels, source)
    found = [int(v) for v in np.flatnonzero(counts) if v != 0]
    if label is None:
        if not found:
            raise InputError(source, "the lumen mask is empty (no non-zero voxel)")
        if len(found) > 1:
            raise InputError(source, f"holds {len(found)} labels: {_listing(counts, found)}; name the colon's with "
                             "--lumen-label (a lumen mask is one label, or several and --lumen-label)")
        return labels != 0
    if not 0 <= label < len(counts) or counts[label] == 0:
        raise InputError(source, f"no voxel has label {label} (--lumen-label); labels present: "
                         f"{_listing(counts, [int(v) for v in np.flatnonzero(counts)])}")
    return labels == label


def _listing(counts: np.ndarray, values: list[int]) -> str:
    """"1 (193465 voxels), 2 (54047 voxels)", the first 20 of ``values``."""
    return ", ".join(f"{v} ({counts[v]} voxels)" for v in values[:20]) + (", ..." if len(values) > 20 else "")


def _label_counts(labels: np.ndarray, source) -> np.ndarray:
    """Voxels per value of a label image (index = value), after its values are checked."""
    from scipy import ndimage

    what = "a lumen mask is a label image (whole numbers 0, 1, ...)"
    if labels.dtype.kind == "f":
        if not np.isfinite(labels.sum(dtype=np.float64)):
            raise InputError(source, f"holds NaN or infinite values: {what}")
        if not np.array_equal(labels, np.rint(labels)):
            raise InputError(source, f"holds fractional values ({labels.dtype} data, "
                             f"{float(labels.min()):g} to {float(labels.max()):g}): a probability "
                             f"map? Threshold it; {what}")
    elif labels.dtype.kind not in "iu":
        raise InputError(source, f"holds {labels.dtype} data: {what}")
    lo, hi = float(labels.min()), float(labels.max())
    if lo < 0:
        raise InputError(source, f"values {lo:g} to {hi:g} look like Hounsfield units (a CT?), not "
                         f"labels: {what}, none negative")
    if hi > MAX_LABEL_VALUE:
        raise InputError(source, f"values up to {hi:g}, far beyond a label's: an intensity image, not "
                         f"labels; {what}, at most {MAX_LABEL_VALUE}")
    counts = ndimage.histogram(labels, 0, int(hi) + 1, int(hi) + 1).astype(np.int64)
    if np.count_nonzero(counts) > MAX_LABELS:
        raise InputError(source, f"holds {np.count_nonzero(counts)} distinct values from {lo:g} to "
                         f"{hi:g}: an intensity image (a CT?), not labels; {what}, at most "
                         f"{MAX_LABELS} of them")
    return counts


def _check_grid(path: Path, info, like: CTVolume) -> None:
    size = tuple(int(v) for v in info.GetSize())
    if size != tuple(like.shape_xyz):
        raise InputError(path, f"not on the CT's grid: size {'x'.join(map(str, size))} voxels, the "
                         f"CT's {'x'.join(map(str, like.shape_xyz))} (resample the mask onto the CT)")
    spacing = np.array(info.GetSpacing(), float)
    if np.any(np.abs(spacing - like.spacing_xyz) > GRID_TOLERANCE["spacing"] * like.spacing_xyz):
        raise InputError(path, f"not on the CT's grid: spacing {np.round(spacing, 4).tolist()} mm, the "
                         f"CT's {np.round(like.spacing_xyz, 4).tolist()} mm")
    origin = np.array(info.GetOrigin(), float)
    if np.max(np.abs(origin - like.origin_xyz)) > GRID_TOLERANCE["origin"] * like.spacing_xyz.min():
        raise InputError(path, f"not on the CT's grid: origin {np.round(origin, 3).tolist()} mm, the "
                         f"CT's {np.round(like.origin_xyz, 3).tolist()} mm")
    direction = np.array(info.GetDirection(), float).reshape(3, 3)
    if np.max(np.abs(direction - like.direction)) > GRID_TOLERANCE["direction"]:
        raise InputError(path, f"not on the CT's grid: direction {np.round(direction, 4).ravel().tolist()}, "
                         f"the CT's {np.round(like.direction, 4).ravel().tolist()} (another orientation)")


def to_sitk(ct: CTVolume, *, dtype=np.int16):
    """``ct`` as a SimpleITK image of rounded HU (``dtype``), its geometry kept."""
    import SimpleITK as sitk

    image = sitk.GetImageFromArray(np.rint(np.asarray(ct.hu_zyx)).astype(dtype))
    image.SetSpacing(tuple(float(v) for v in ct.spacing_xyz))
    image.SetOrigin(tuple(float(v) for v in ct.origin_xyz))
    image.SetDirection(tuple(float(v) for v in ct.direction.ravel()))
    return image


def write_ct(path: str | Path, ct: CTVolume) -> None:
    """Write a NIfTI/MHA/NRRD file (int16 HU)."""
    import SimpleITK as sitk

    sitk.WriteImage(to_sitk(ct), str(path), useCompression=True)


def write_dicom_series(folder: str | Path, ct: CTVolume, *, series_uid_seed: int = 0,
                       description: str = "colonmatch synthetic phantom",
                       series_number: int | None = None) -> None:
    """Write a CT as an anonymous DICOM series, one file a slice (no real patient fields):
    :func:`colonmatch.io.dicom.write_series` of its int16 image (:func:`to_sitk`)."""
    write_series(folder, to_sitk(ct), series_uid_seed=series_uid_seed, description=description,
                 series_number=series_number)

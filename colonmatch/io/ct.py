"""CT volumes through SimpleITK, with their physical frame kept exactly (LPS, mm).

Only the voxel array and its geometry leave this module: DICOM patient fields are never read
into the returned object, so they cannot reach an output or a log.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError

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


def _is_ct_file(path: Path) -> bool:
    name = path.name.lower()
    return any(name.endswith(s) for s in CT_SUFFIXES)


def read_ct(path: str | Path) -> CTVolume:
    """Read a DICOM series folder or a NIfTI/MHA/MHD/NRRD file into HU, in physical mm."""
    import SimpleITK as sitk

    path = Path(path)
    if not path.exists():
        raise InputError(path, "CT not found")
    try:
        if path.is_dir():
            reader = sitk.ImageSeriesReader()
            ids = reader.GetGDCMSeriesIDs(str(path))
            if not ids:
                raise InputError(path, "folder holds no DICOM series")
            # The series with most slices is the CT; others are scouts or reformats.
            files = max((reader.GetGDCMSeriesFileNames(str(path), i) for i in ids), key=len)
            reader.SetFileNames(files)
            image = reader.Execute()
        elif _is_ct_file(path):
            image = sitk.ReadImage(str(path))
        else:
            raise InputError(path, f"not a CT file; give a DICOM folder or one of {', '.join(CT_SUFFIXES)}")
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else "unreadable"
        raise InputError(path, f"cannot read CT ({first})") from None
    if image.GetDimension() != 3 or image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError(path, f"expected a 3D scalar image, got {image.GetDimension()}D "
                         f"with {image.GetNumberOfComponentsPerPixel()} component(s)")
    size = image.GetSize()
    if min(size) < 2:
        raise InputError(path, f"image is empty or 2D (size {size})")
    hu = sitk.GetArrayFromImage(image).astype(np.float32, copy=False)
    return CTVolume(
        hu_zyx=hu,
        spacing_xyz=np.array(image.GetSpacing(), float),
        origin_xyz=np.array(image.GetOrigin(), float),
        direction=np.array(image.GetDirection(), float).reshape(3, 3),
    )


def to_sitk(ct: CTVolume, *, dtype=np.int16):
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


def write_dicom_series(folder: str | Path, ct: CTVolume, *, series_uid_seed: int = 0) -> None:
    """Write a CT as an anonymous DICOM series, one file a slice (no real patient fields)."""
    import SimpleITK as sitk

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    image = to_sitk(ct)
    # Fixed, obviously synthetic UIDs under the documentation root 1.2.826.0.1.3680043.2.1125
    # so that the same seed gives the same bytes.
    root = f"1.2.826.0.1.3680043.2.1125.{series_uid_seed}"
    direction = image.GetDirection()
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    tags = {
        "0010|0010": "PHANTOM^COLONMATCH",
        "0010|0020": "PHANTOM",
        "0008|0060": "CT",
        "0008|0020": "20000101",
        "0008|0030": "000000",
        "0020|000d": root + ".1",
        "0020|000e": root + ".2",
        "0020|0037": "\\".join(f"{v:.9f}" for v in (*direction[0::3], *direction[1::3])),
        "0028|1052": "0",
        "0028|1053": "1",
        "0008|103e": "colonmatch synthetic phantom",
    }
    for k in range(image.GetDepth()):
        sl = image[:, :, k]
        for tag, value in tags.items():
            sl.SetMetaData(tag, value)
        sl.SetMetaData("0008|0018", f"{root}.3.{k + 1}")
        sl.SetMetaData("0020|0013", str(k + 1))
        sl.SetMetaData("0020|0032", "\\".join(f"{v:.6f}" for v in image.TransformIndexToPhysicalPoint((0, 0, k))))
        writer.SetFileName(str(folder / f"slice_{k:04d}.dcm"))
        writer.Execute(sl)

"""CT volumes through SimpleITK, with their physical frame kept exactly (LPS, mm).

Only the voxel array and its geometry leave this module: DICOM patient fields are never read
into the returned object, so they cannot reach an output or a log.
"""

from __future__ import annotations

import dataclasses
import gzip
import struct
import zlib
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


# Bounds of a CT this tool can use, checked from the header before any voxel is allocated.
# Spacing: micro-CT reaches 0.01 mm, clinical CTC uses 0.5-2.5 mm slices; 20 mm is coarser than
# any scan a colon could be meshed from, and a spacing outside this range is a header written in
# the wrong unit (m, um) or a broken one (a 1e6 mm spacing made the CTC stage ask for 79 PiB).
SPACING_MM = (0.01, 20.0)
# 2^30 voxels is 4 GiB as float32 HU, four times a 512 x 512 x 1000 CTC; more is a broken header
# or a scan this stage cannot hold in memory anyway.
MAX_VOXELS = 2**30


@dataclasses.dataclass(frozen=True)
class SeriesInfo:
    """One DICOM series of a folder, as ``--list-series`` shows it.

    Only these header fields are read (no patient, study or institution field): they say
    which series is the CT without saying whose it is.

    Attributes:
        uid: SeriesInstanceUID (0020|000e); "" when the files leave it empty.
        number: SeriesNumber (0020|0011), or None when absent.
        description: SeriesDescription (0008|103e), "" when absent.
        modality: Modality (0008|0060), "" when absent.
        n_slices: files of the series.
        size_xy: (columns, rows) of its first slice.
        files: the slice files, sorted along the slice normal (GDCM's order).
    """

    uid: str
    number: int | None
    description: str
    modality: str
    n_slices: int
    size_xy: tuple[int, int]
    files: tuple[str, ...] = dataclasses.field(repr=False)

    def describe(self, position: int) -> str:
        """One line: ``#position``, UID, number, modality, description, slices, size."""
        number = "-" if self.number is None else str(self.number)
        return (f"#{position} {self.uid or '(no UID)'} number {number} {self.modality or '?'} "
                f"\"{self.description}\" {self.n_slices} slices {self.size_xy[0]}x{self.size_xy[1]}")


SERIES_HELP = ("pass --series with its SeriesInstanceUID, a unique prefix of it, its SeriesNumber "
               "(digits) or #K (the K-th series listed)")


def list_series(folder: str | Path) -> list[SeriesInfo]:
    """The DICOM series of ``folder``, ordered by SeriesInstanceUID (``#1`` first).

    Raises:
        InputError: the folder is missing or holds no DICOM series.
    """
    import SimpleITK as sitk

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "not a DICOM folder" if folder.exists() else "CT not found")
    reader = sitk.ImageSeriesReader()
    # GDCM warns on stderr ("No Series were found") before the error below says so.
    warn = sitk.ProcessObject.GetGlobalWarningDisplay()
    sitk.ProcessObject.SetGlobalWarningDisplay(False)
    try:
        ids = sorted(reader.GetGDCMSeriesIDs(str(folder)))
        found = []
        for uid in ids:
            files = tuple(reader.GetGDCMSeriesFileNames(str(folder), uid))
            if not files:
                continue
            head = _header(files[0])
            found.append(SeriesInfo(
                uid=uid, number=_series_number(_tag(head, "0020|0011")),
                description=_tag(head, "0008|103e"), modality=_tag(head, "0008|0060"),
                n_slices=len(files), size_xy=tuple(int(v) for v in head.GetSize()[:2]), files=files))
    except RuntimeError as exc:
        last = str(exc).strip().splitlines()[-1] if str(exc).strip() else "unreadable"
        raise InputError(folder, f"cannot read the DICOM series ({last})") from None
    finally:
        sitk.ProcessObject.SetGlobalWarningDisplay(warn)
    if not found:
        raise InputError(folder, "folder holds no DICOM series")
    return found


def _tag(reader, key: str) -> str:
    return reader.GetMetaData(key).strip() if reader.HasMetaDataKey(key) else ""


def _series_number(text: str) -> int | None:
    try:
        return int(text)
    except ValueError:
        return None


def choose_series(folder: str | Path, series: str | None = None) -> SeriesInfo:
    """The series of ``folder`` that ``series`` names (see :data:`SERIES_HELP`).

    With one series and no ``series``, that one. With several and no ``series``, or one that
    names none or several, an InputError listing them all: the supine and prone scans of a
    CTC have about the same slice count, so taking the largest would pick one at random.
    """
    found = list_series(folder)
    listing = "; ".join(s.describe(k) for k, s in enumerate(found, start=1))
    if series is None:
        if len(found) == 1:
            return found[0]
        raise InputError(folder, f"holds {len(found)} DICOM series: {listing}. Choose one: "
                         f"{SERIES_HELP} (colonmatch ctc CT --list-series lists them)")
    key = series.strip()
    if key.startswith("#") and key[1:].isdigit():
        k = int(key[1:])
        matches = [found[k - 1]] if 1 <= k <= len(found) else []
    elif key.isdigit():
        matches = [s for s in found if s.number == int(key)]
    else:
        matches = [s for s in found if s.uid == key] or [s for s in found if key and s.uid.startswith(key)]
    if len(matches) == 1:
        return matches[0]
    problem = "names no series" if not matches else f"names {len(matches)} series"
    raise InputError("--series", f"{series!r} {problem} of {folder}: {listing}; {SERIES_HELP}")


def read_ct(path: str | Path, series: str | None = None) -> CTVolume:
    """Read a DICOM series folder or a NIfTI/MHA/MHD/NRRD file into HU, in physical mm.

    The whole input is checked before it is used: geometry (spacing within
    :data:`SPACING_MM`, at most :data:`MAX_VOXELS` voxels) from the header before the voxels
    are read, the file's length against what the header describes (SimpleITK zero-fills a
    truncated NIfTI), evenly spaced DICOM slices, and finite HU.

    Args:
        series: a DICOM folder's series (:func:`choose_series`): needed when it holds several.

    Raises:
        InputError: naming the file and what is wrong with it.
    """
    import SimpleITK as sitk

    path = Path(path)
    if not path.exists():
        raise InputError(path, "CT not found")
    if series is not None and not path.is_dir():
        raise InputError("--series", f"{path} is a single image, not a DICOM folder")
    try:
        if path.is_dir():
            files = choose_series(path, series).files
            first = _header(files[0])
            _check_size(path, (*first.GetSize()[:2], len(files)))
            reader = sitk.ImageSeriesReader()
            reader.SetFileNames(files)
            # Each slice's header, for its position only (_check_slices); ITK's own warning on
            # uneven slices goes to stderr, where the error below says it in one line.
            reader.MetaDataDictionaryArrayUpdateOn()
            warn = sitk.ProcessObject.GetGlobalWarningDisplay()
            sitk.ProcessObject.SetGlobalWarningDisplay(False)
            try:
                image = reader.Execute()
            finally:
                sitk.ProcessObject.SetGlobalWarningDisplay(warn)
            _check_slices(path, image, reader)
        elif _is_ct_file(path):
            _checked_header(path, "scalar image")
            _check_complete(path)
            image = sitk.ReadImage(str(path))
        else:
            raise InputError(path, f"not a CT file; give a DICOM folder or one of {', '.join(CT_SUFFIXES)}")
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else "unreadable"
        raise InputError(path, f"cannot read CT ({first})") from None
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


def _check_slices(folder: Path, image, reader) -> None:
    """InputError when a slice is not where the image's geometry puts it (missing slices,
    uneven spacing, a tilted gantry): ITK spreads the slices evenly between the first and
    the last, so every slice past a gap would sit at the wrong height without a word."""
    n, dz = image.GetDepth(), image.GetSpacing()[2]
    for k in range(n):
        key = "0020|0032"               # ImagePositionPatient: the one tag read per slice
        if not reader.HasMetaDataKey(k, key):
            return                      # no positions to check (not a CT series GDCM sorted)
        try:
            actual = np.array([float(v) for v in reader.GetMetaData(k, key).split("\\")], float)
        except ValueError:
            return
        if actual.shape != (3,):
            return
        expected = np.array(image.TransformIndexToPhysicalPoint((0, 0, k)), float)
        off = float(np.linalg.norm(actual - expected))
        if off > 0.1 * dz:
            raise InputError(folder, f"slices are not evenly spaced: slice {k + 1} of {n} lies {off:.2f} mm "
                             f"from where the mean spacing of {dz:g} mm puts it (missing slices?)")


def check_ct(ct: CTVolume, *, source: str | Path = "CT volume") -> CTVolume:
    """``ct`` itself when its shape, geometry and HU are usable, else InputError naming ``source``."""
    hu = np.asarray(ct.hu_zyx)
    if hu.ndim != 3:
        raise InputError(source, f"expected a 3D image, got shape {hu.shape}")
    _check_size(source, ct.shape_xyz)
    _check_geometry(source, ct.spacing_xyz, ct.origin_xyz, np.ravel(ct.direction))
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
            no voxel set, no voxel of ``label``).
    """
    import SimpleITK as sitk

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "lumen mask not found" if not path.exists()
                         else "a lumen mask is one image file, not a folder")
    if not _is_ct_file(path):
        raise InputError(path, f"a lumen mask must be one of {', '.join(CT_SUFFIXES)}")
    try:
        info = _checked_header(path, "label image")
        _check_grid(path, info, like)
        _check_complete(path, "labels")
        labels = sitk.GetArrayFromImage(sitk.ReadImage(str(path)))
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else "unreadable"
        raise InputError(path, f"cannot read the lumen mask ({first})") from None
    mask = labels != 0 if label is None else labels == label
    if not mask.any():
        if label is None:
            raise InputError(path, "the lumen mask is empty (no non-zero voxel)")
        present = np.unique(labels)
        shown = ", ".join(f"{v:g}" for v in present[:20]) + (", ..." if len(present) > 20 else "")
        raise InputError(path, f"no voxel has label {label} (--lumen-label); labels present: {shown}")
    return mask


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


def _checked_header(path: Path, what: str):
    """The header of a 3D one-component image file, its size and geometry checked."""
    info = _header(str(path))
    if info.GetDimension() != 3 or info.GetNumberOfComponents() != 1:
        raise InputError(path, f"expected a 3D {what}, got {info.GetDimension()}D "
                         f"with {info.GetNumberOfComponents()} component(s)")
    _check_size(path, info.GetSize())
    _check_geometry(path, info.GetSpacing(), info.GetOrigin(), info.GetDirection())
    return info


def _header(file: str):
    """A SimpleITK reader holding ``file``'s header only (size, spacing, ...), no voxels."""
    import SimpleITK as sitk

    reader = sitk.ImageFileReader()
    reader.SetFileName(file)
    reader.ReadImageInformation()
    return reader


def _check_size(source, size) -> None:
    size = tuple(int(v) for v in size)
    if len(size) != 3 or min(size) < 2:
        raise InputError(source, f"image is empty or 2D (size {size})")
    n = int(np.prod(size, dtype=object))
    if n > MAX_VOXELS:
        raise InputError(source, f"{' x '.join(map(str, size))} = {n:.3g} voxels, more than the "
                         f"{MAX_VOXELS:.3g} a CT may have here (a broken header?)")


def _check_geometry(source, spacing, origin, direction) -> None:
    spacing = np.asarray(spacing, float)
    lo, hi = SPACING_MM
    if not (np.all(np.isfinite(spacing)) and np.all(spacing >= lo) and np.all(spacing <= hi)):
        raise InputError(source, f"voxel spacing {tuple(float(v) for v in spacing)} mm is outside "
                         f"{lo:g}-{hi:g} mm per axis: not a CT's (wrong unit in the header?)")
    if not np.all(np.isfinite(np.asarray(origin, float))):
        raise InputError(source, f"origin {tuple(origin)} is not finite")
    D = np.asarray(direction, float).reshape(3, 3)
    if not np.all(np.isfinite(D)) or abs(np.linalg.det(D)) < 1e-6:
        raise InputError(source, "direction matrix is not finite or singular: the image axes "
                         "do not span space")


def _check_complete(path: Path, values: str = "Hounsfield units") -> None:
    """InputError when ``path`` holds fewer bytes than its header describes, or NaN in NIfTI.

    SimpleITK zero-fills a truncated NIfTI (a CT cut at half its slices read as 27 % of its
    lumen), reads NIfTI's NaN as 0, and prints MetaIO's complaint about a short MHA over
    several lines; NRRD's own reader reports a short file itself.
    """
    name = path.name.lower()
    if name.endswith((".nii", ".nii.gz")):
        _check_nifti(path, values)
    elif name.endswith((".mha", ".mhd")):
        _check_metaio(path)


def _check_nifti(path: Path, values: str) -> None:
    with path.open("rb") as fh:
        gz = fh.read(2) == b"\x1f\x8b"
    bad = 0
    try:
        with (gzip.open(path, "rb") if gz else path.open("rb")) as fh:
            head = fh.read(540)
            layout = _nifti_layout(head)
            if layout is None:
                return                      # not a NIfTI header: SimpleITK's message is better
            offset, n_voxels, dtype = layout
            need = offset + n_voxels * dtype.itemsize
            if dtype.kind == "f":           # integer voxels cannot be NaN: float ones are read
                data = head + fh.read()
                have = len(data)
                voxels = np.frombuffer(data, dtype, min(n_voxels, max(have - offset, 0) // dtype.itemsize),
                                       offset)
                bad = voxels.size - int(np.count_nonzero(np.isfinite(voxels)))
                del data, voxels
            elif gz and _gzip_isize(path) == need % 2**32:
                return                      # the trailer's length agrees: the usual, quick case
            elif gz:                        # else the stream's length is known once read
                have = len(head)
                while chunk := fh.read(1 << 22):
                    have += len(chunk)
            else:
                have = path.stat().st_size
    except EOFError:
        raise InputError(path, "truncated: the gzip stream ends before its end marker") from None
    except (gzip.BadGzipFile, zlib.error) as exc:
        raise InputError(path, f"damaged gzip stream ({exc})") from None
    if have < need:
        raise InputError(path, f"truncated: the NIfTI header describes {need} bytes "
                         f"(header and voxels), the {'decompressed ' if gz else ''}file holds {have}")
    if bad:
        raise InputError(path, f"{bad} voxel(s) NaN or infinite: not {values}")


def _gzip_isize(path: Path) -> int:
    """The gzip trailer's ISIZE: the length of the (last member's) data, modulo 2^32.

    In a truncated file these 4 bytes are compressed data, equal to the expected length
    by chance once in 2^32.
    """
    with path.open("rb") as fh:
        fh.seek(-4, 2)
        return struct.unpack("<I", fh.read(4))[0]


# NIfTI datatype codes of the scalar voxel types, as numpy types (byte order added).
_NIFTI_TYPES = {2: "u1", 4: "i2", 8: "i4", 16: "f4", 64: "f8", 256: "i1", 512: "u2", 768: "u4",
                1024: "i8", 1280: "u8"}


def _nifti_layout(head: bytes) -> tuple[int, int, np.dtype] | None:
    """(voxel offset, voxel count, voxel dtype) of a NIfTI-1 or NIfTI-2 header; None if it is
    not one, or not of a scalar type (SimpleITK then says what is wrong)."""
    for e in "<>":
        if len(head) >= 348 and struct.unpack(e + "i", head[:4])[0] == 348:
            datatype = struct.unpack(e + "h", head[70:72])[0]
            dim = struct.unpack(e + "8h", head[40:56])
            offset, header = struct.unpack(e + "f", head[108:112])[0], 352
            break
        if len(head) >= 540 and struct.unpack(e + "i", head[:4])[0] == 540:
            datatype = struct.unpack(e + "h", head[12:14])[0]
            dim = struct.unpack(e + "8q", head[16:80])
            offset, header = struct.unpack(e + "q", head[168:176])[0], 544
            break
    else:
        return None
    nd = dim[0]
    if not (1 <= nd <= 7 and all(d >= 1 for d in dim[1:nd + 1]) and datatype in _NIFTI_TYPES
            and np.isfinite(offset)):
        return None
    return (max(int(offset), header), int(np.prod(dim[1:nd + 1], dtype=object)),
            np.dtype(e + _NIFTI_TYPES[datatype]))


_MET_BYTES = {"MET_CHAR": 1, "MET_UCHAR": 1, "MET_SHORT": 2, "MET_USHORT": 2, "MET_INT": 4,
              "MET_UINT": 4, "MET_LONG_LONG": 8, "MET_ULONG_LONG": 8, "MET_FLOAT": 4,
              "MET_DOUBLE": 8}


def _check_metaio(path: Path) -> None:
    header: dict[str, str] = {}
    with path.open("rb") as fh:
        while "ElementDataFile" not in header:
            key, sep, value = fh.readline(4096).decode("latin-1").partition("=")
            if not sep or len(header) > 200:
                return                      # not a header SimpleITK reads: its message then
            header[key.strip()] = value.strip()
        start = fh.tell()
    data = header["ElementDataFile"]
    if int(header.get("HeaderSize", "0") or 0) != 0 or data == "LIST" or "%" in data or " " in data:
        return                              # layouts this check does not follow
    if data == "LOCAL":
        have = path.stat().st_size - start
    elif (path.parent / data).is_file():
        have = (path.parent / data).stat().st_size
    else:
        raise InputError(path, f"its voxel file {data} is missing")
    try:
        if header.get("CompressedData", "False").lower() == "true":
            need = int(header.get("CompressedDataSize", "0"))
        else:
            dims = [int(v) for v in header["DimSize"].split()]
            need = (int(np.prod(dims, dtype=object)) * _MET_BYTES[header["ElementType"]]
                    * int(header.get("ElementNumberOfChannels", "1")))
    except (KeyError, ValueError):
        return
    if have < need:
        where = "the file" if data == "LOCAL" else data
        raise InputError(path, f"truncated: the header describes {need} bytes of voxels, "
                         f"{where} holds {have}")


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


def write_dicom_series(folder: str | Path, ct: CTVolume, *, series_uid_seed: int = 0,
                       description: str = "colonmatch synthetic phantom",
                       series_number: int | None = None) -> None:
    """Write a CT as an anonymous DICOM series, one file a slice (no real patient fields).

    Args:
        series_uid_seed: makes the study, series and instance UIDs: distinct seeds give
            distinct series, which may share a folder.
        description: SeriesDescription (0008|103e).
        series_number: SeriesNumber (0020|0011); not written when None.
    """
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
        "0008|103e": description,
    }
    if series_number is not None:
        tags["0020|0011"] = str(int(series_number))
    for k in range(image.GetDepth()):
        sl = image[:, :, k]
        for tag, value in tags.items():
            sl.SetMetaData(tag, value)
        sl.SetMetaData("0008|0018", f"{root}.3.{k + 1}")
        sl.SetMetaData("0020|0013", str(k + 1))
        sl.SetMetaData("0020|0032", "\\".join(f"{v:.6f}" for v in image.TransformIndexToPhysicalPoint((0, 0, k))))
        writer.SetFileName(str(folder / f"slice_{k:04d}.dcm"))
        writer.Execute(sl)

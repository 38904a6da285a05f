"""A CT file's integrity, checked before its voxels are used: header bounds, and the file's
length against what its header describes.

SimpleITK reads what it is given: a spacing in the wrong unit, a header asking for petabytes,
a NIfTI cut short (zero-filled), NaN voxels in NIfTI (read as 0), or an MHA missing its data.
These checks read the header only (:func:`read_header`), or the file's bytes without
SimpleITK (the NIfTI-1/-2 and MetaIO layouts), and raise an InputError naming the file.
"""

from __future__ import annotations

import gzip
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError

# Bounds of a CT this tool can use, checked from the header before any voxel is allocated.
# Spacing: micro-CT reaches 0.01 mm, clinical CTC uses 0.5-2.5 mm slices; 20 mm is coarser than
# any scan a colon could be meshed from, and a spacing outside this range is a header written in
# the wrong unit (m, um) or a broken one (a 1e6 mm spacing made the CTC stage ask for 79 PiB).
SPACING_MM = (0.01, 20.0)
# 2^30 voxels is 4 GiB as float32 HU, four times a 512 x 512 x 1000 CTC; more is a broken header
# or a scan this stage cannot hold in memory anyway.
MAX_VOXELS = 2**30
# How far the direction cosines may stray from a rotation (D^T D = I, absolute): DICOM writes
# them to 6 decimals and NIfTI keeps float32 quaternions (1e-7); a scaled or sheared matrix
# (a header edited by hand, an affine with the spacing folded in) is off by 0.1 or more.
ORTHONORMAL_TOLERANCE = 1e-3


def checked_header(path: Path, what: str):
    """The header of a 3D one-component image file, its size and geometry checked."""
    info = read_header(str(path))
    if info.GetDimension() != 3 or info.GetNumberOfComponents() != 1:
        raise InputError(path, f"expected a 3D {what}, got {info.GetDimension()}D "
                         f"with {info.GetNumberOfComponents()} component(s)")
    check_size(path, info.GetSize())
    check_geometry(path, info.GetSpacing(), info.GetOrigin(), info.GetDirection())
    return info


def read_header(file: str):
    """A SimpleITK reader holding ``file``'s header only (size, spacing, ...), no voxels."""
    import SimpleITK as sitk

    check_name(file)
    reader = sitk.ImageFileReader()
    reader.SetFileName(file)
    reader.ReadImageInformation()
    return reader


def check_name(path: str | Path) -> None:
    """InputError naming ``path`` unless its name is UTF-8: SimpleITK takes file names as
    UTF-8 and, given one that is not, aborts the whole process instead of raising."""
    text = os.fspath(path)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(ascii(text), "its name is not valid UTF-8, which the CT reader "
                         "(SimpleITK) cannot open; rename it") from None


def check_size(source, size) -> None:
    """InputError naming ``source`` unless ``size`` (x, y, z voxels) is 3D and at most
    :data:`MAX_VOXELS`."""
    size = tuple(int(v) for v in size)
    if len(size) != 3 or min(size) < 2:
        raise InputError(source, f"image is empty or 2D (size {size})")
    n = int(np.prod(size, dtype=object))
    if n > MAX_VOXELS:
        raise InputError(source, f"{' x '.join(map(str, size))} = {n:.3g} voxels, more than the "
                         f"{MAX_VOXELS:.3g} a CT may have here (a broken header?)")


def check_geometry(source, spacing, origin, direction) -> None:
    """InputError naming ``source`` unless the spacing (mm, within :data:`SPACING_MM`), origin
    and direction cosines (9, non-singular) are a CT's."""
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
    off = float(np.max(np.abs(D.T @ D - np.eye(3))))
    if off > ORTHONORMAL_TOLERANCE:
        raise InputError(source, f"direction matrix {np.round(D, 4).ravel().tolist()} is not a rotation "
                         f"(its columns are not unit length and perpendicular: off by {off:.3g}): "
                         "a scaled or sheared header would stretch every distance on the colon")


def check_complete(path: Path, values: str = "Hounsfield units") -> None:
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


# DICOM value representations with a 4-byte length in explicit VR (PS3.5 7.1.2).
_LONG_VRS = {b"OB", b"OD", b"OF", b"OL", b"OV", b"OW", b"SQ", b"SV", b"UC", b"UN", b"UR", b"UT", b"UV"}
_UNDEFINED = 0xFFFFFFFF


def dicom_truncation(path: Path) -> str | None:
    """Where a DICOM Part 10 file ends before its last element does, or None when every
    element is whole (or the file is not one this walk can follow: no preamble, deflated).

    GDCM leaves a file it cannot parse out of every series without a word; this tells a file
    cut short from a whole one that holds no image (a dose report, a structured report).
    Walks the elements by their lengths, sequences and items of undefined length included.
    """
    data = path.read_bytes()
    if data[128:132] != b"DICM":
        return None
    try:
        pos, syntax = _dicom_meta(data)
        if syntax == "1.2.840.10008.1.2.1.99":
            return None                         # deflated: the data set is one zlib stream
        explicit = syntax != "1.2.840.10008.1.2"
        order = ">" if syntax == "1.2.840.10008.1.2.2" else "<"
        _walk(data, pos, explicit, order, until_delimiter=False)
    except _Truncated as cut:
        return str(cut)
    return None


class _Truncated(Exception):
    pass


def _dicom_meta(data: bytes) -> tuple[int, str]:
    """End of the file meta group (explicit VR little endian) and its transfer syntax UID."""
    pos, syntax = 132, "1.2.840.10008.1.2.1"
    while pos + 8 <= len(data) and struct.unpack_from("<H", data, pos)[0] == 0x0002:
        element, vr = struct.unpack_from("<H", data, pos + 2)[0], data[pos + 4:pos + 6]
        if vr in _LONG_VRS:
            length, start = struct.unpack_from("<I", data, pos + 8)[0], pos + 12
        else:
            length, start = struct.unpack_from("<H", data, pos + 6)[0], pos + 8
        if start + length > len(data):
            raise _Truncated(f"it ends inside its file meta element (0002,{element:04X})")
        if element == 0x0010:
            syntax = data[start:start + length].rstrip(b"\0 ").decode("ascii", "replace")
        pos = start + length
    return pos, syntax


def _walk(data: bytes, pos: int, explicit: bool, order: str, *, until_delimiter: bool) -> int:
    """Position after the elements from ``pos`` (after the delimiter, with ``until_delimiter``)."""
    n = len(data)
    while pos < n:
        if pos + 8 > n:
            raise _Truncated(f"it ends inside an element's header, {pos + 8 - n} bytes short")
        group, element = struct.unpack_from(order + "HH", data, pos)
        if group == 0xFFFE:                     # item and delimiters: tag and 4-byte length
            length = struct.unpack_from(order + "I", data, pos + 4)[0]
            pos += 8
            if element in (0xE00D, 0xE0DD):
                return pos
            if length == _UNDEFINED:
                pos = _walk(data, pos, explicit, order, until_delimiter=True)
                continue
        elif explicit and data[pos + 4:pos + 6] in _LONG_VRS:
            if pos + 12 > n:
                raise _Truncated(f"it ends inside the header of element ({group:04X},{element:04X})")
            length = struct.unpack_from(order + "I", data, pos + 8)[0]
            pos += 12
        elif explicit:
            length = struct.unpack_from(order + "H", data, pos + 6)[0]
            pos += 8
        else:
            length = struct.unpack_from(order + "I", data, pos + 4)[0]
            pos += 8
        if length == _UNDEFINED:                # a sequence, or encapsulated pixel data
            pos = _walk(data, pos, explicit, order, until_delimiter=True)
            continue
        if pos + length > n:
            raise _Truncated(f"it ends inside element ({group:04X},{element:04X}), "
                             f"{pos + length - n} of its {length} bytes missing")
        pos += length
    if until_delimiter:
        raise _Truncated("it ends inside a sequence (no end delimiter)")
    return pos

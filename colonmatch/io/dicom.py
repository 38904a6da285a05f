"""DICOM folders: which series is the CT (:func:`choose_series`), reading one, and the
anonymous series writer of the phantom and the tests.

Only the series' identifying fields are read (UID, number, description, modality, size):
never a patient, study or institution field.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.ct_integrity import check_name, check_size, dicom_truncation, read_header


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
        return (f"#{position} {_printable(self.uid) or '(no UID)'} number {number} "
                f"{_printable(self.modality) or '?'} \"{_printable(self.description)}\" "
                f"{self.n_slices} slices {self.size_xy[0]}x{self.size_xy[1]}")


def _printable(text: str) -> str:
    """``text`` with control characters escaped: a header's line break would split the one
    line of a listing or an error."""
    return "".join(c if c.isprintable() else ascii(c)[1:-1] for c in text)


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
    check_name(folder)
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
            for f in files:
                check_name(f)
            head = read_header(files[0])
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
        raise InputError(folder, "folder holds no DICOM series" + _no_series_hint(folder))
    return found


def _no_series_hint(folder: Path) -> str:
    """Where the slices may be instead: a DICOMDIR's media keep them in subfolders, which
    GDCM does not search."""
    subfolders = sorted(p.name for p in folder.iterdir() if p.is_dir())
    if subfolders:
        shown = ", ".join(subfolders[:5]) + (", ..." if len(subfolders) > 5 else "")
        return f" (its subfolders {shown} are not searched: give the folder that holds the slice files)"
    if any(p.name.upper() == "DICOMDIR" for p in folder.iterdir()):
        return " (only a DICOMDIR index: the slice files it lists are elsewhere)"
    return ""


def _tag(reader, key: str) -> str:
    return reader.GetMetaData(key).strip() if reader.HasMetaDataKey(key) else ""


def _series_number(text: str) -> int | None:
    try:
        return int(text)
    except ValueError:
        return None


def choose_series(folder: str | Path, series: str | None = None, *,
                  found: list[SeriesInfo] | None = None) -> SeriesInfo:
    """The series of ``folder`` that ``series`` names (see :data:`SERIES_HELP`).

    With one series and no ``series``, that one. With several and no ``series``, or one that
    names none or several, an InputError listing them all: the supine and prone scans of a
    CTC have about the same slice count, so taking the largest would pick one at random.
    """
    found = list_series(folder) if found is None else found
    listing = "; ".join(s.describe(k) for k, s in enumerate(found, start=1))
    if series is None:
        if len(found) == 1:
            return found[0]
        raise InputError(folder, f"holds {len(found)} DICOM series: {listing}. Choose one: "
                         f"{SERIES_HELP} (colonmatch ctc CT --list-series lists them)")
    key = series.strip()
    # ASCII digits only: "²".isdigit() is true, and int("²") raises.
    if key.startswith("#") and _is_number(key[1:]):
        k = int(key[1:])
        matches = [found[k - 1]] if 1 <= k <= len(found) else []
    elif _is_number(key):
        matches = [s for s in found if s.number == int(key)]
    else:
        matches = [s for s in found if s.uid == key] or [s for s in found if key and s.uid.startswith(key)]
    if len(matches) == 1:
        return matches[0]
    problem = "names no series" if not matches else f"names {len(matches)} series"
    raise InputError("--series", f"{series!r} {problem} of {folder}: {listing}; {SERIES_HELP}")


def _is_number(text: str) -> bool:
    return text.isascii() and text.isdigit()


def read_series(folder: Path, series: str | None = None):
    """The SimpleITK image of the series of ``folder`` that ``series`` names
    (:func:`choose_series`), its size checked from the first slice's header before the
    voxels are read and its slices checked to lie where its geometry puts them.

    Raises:
        InputError: naming the folder (no series, several and none chosen, uneven slices);
            SimpleITK's RuntimeError for a file it cannot read.
    """
    import SimpleITK as sitk

    found = list_series(folder)
    _check_unread(folder, found)
    files = choose_series(folder, series, found=found).files
    first = read_header(files[0])
    check_size(folder, (*first.GetSize()[:2], len(files)))
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(files)
    # Each slice's header, for its position only (_check_slices); ITK's own warning on
    # uneven slices goes to stderr, where the error below says it in one line.
    reader.MetaDataDictionaryArrayUpdateOn()
    warn = sitk.ProcessObject.GetGlobalWarningDisplay()
    sitk.ProcessObject.SetGlobalWarningDisplay(False)
    try:
        image = reader.Execute()
    except RuntimeError:
        _check_slice_sizes(folder, files)
        raise
    finally:
        sitk.ProcessObject.SetGlobalWarningDisplay(warn)
    _check_slices(folder, image, reader)
    return image


def _check_unread(folder: Path, found: list[SeriesInfo]) -> None:
    """InputError naming a DICOM file of ``folder`` that no series holds because it is cut
    short: GDCM leaves a slice cut by a byte, or to 1000 bytes, out of its series without a
    word, and the CT would be read without it. A whole file of no series (a dose report, a
    DICOMDIR, notes) is no error."""
    listed = {Path(f).name for s in found for f in s.files}
    for path in sorted(folder.iterdir()):
        if path.name in listed or path.name.upper() == "DICOMDIR" or not path.is_file():
            continue
        with path.open("rb") as fh:
            magic = fh.read(132)[128:]
        if magic == b"DICM":
            cut = dicom_truncation(path)
        elif path.suffix.lower() in (".dcm", ".dicom") and not _readable(path):
            cut = "no DICOM reader can parse it"
        else:
            continue                    # not a DICOM file (notes, a viewer's index)
        if cut:
            raise InputError(path, f"a DICOM file of {folder.name} is truncated or damaged "
                             f"({path.stat().st_size} bytes: {cut}); its series would be read "
                             "without it: restore the file or remove it")


def _readable(path: Path) -> bool:
    try:
        read_header(str(path))
    except RuntimeError:
        return False
    return True


def _check_slice_sizes(folder: Path, files: tuple[str, ...]) -> None:
    """InputError listing which slices have which size, when they differ (a series ITK then
    refuses only with "Size: [320, 200, 1]")."""
    sizes: dict[tuple[int, int], list[str]] = {}
    for f in files:
        try:
            size = tuple(int(v) for v in read_header(f).GetSize()[:2])
        except RuntimeError:
            continue
        sizes.setdefault(size, []).append(Path(f).name)
    if len(sizes) > 1:
        parts = [f"{len(names)} of {c}x{r} ({', '.join(names[:3])}{', ...' if len(names) > 3 else ''})"
                 for (c, r), names in sorted(sizes.items(), key=lambda kv: -len(kv[1]))]
        raise InputError(folder, f"its slices differ in size (columns x rows): {'; '.join(parts)}; "
                         "a series is one size")


def _check_slices(folder: Path, image, reader) -> None:
    """InputError when a slice is not where the image's geometry puts it (missing slices,
    uneven spacing, a tilted gantry): ITK spreads the slices evenly between the first and
    the last, so every slice past a gap would sit at the wrong height without a word."""
    n, dz = image.GetDepth(), image.GetSpacing()[2]
    positions = []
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
        positions.append(actual)
    # A slice copied under another name: GDCM keeps both, at one position, and sorts the
    # series by file name instead.
    names = [Path(f).name for f in reader.GetFileNames()]
    P = np.array(positions)
    order = np.lexsort(P.T)
    same = np.flatnonzero(np.linalg.norm(np.diff(P[order], axis=0), axis=1) < 1e-3)
    if same.size and len(names) == n:
        a, b = sorted((names[order[same[0]]], names[order[same[0] + 1]]))
        raise InputError(folder, f"two slices lie at the same position, {a} and {b} (a duplicate "
                         "file?): remove one")
    for k, actual in enumerate(positions):
        expected = np.array(image.TransformIndexToPhysicalPoint((0, 0, k)), float)
        off = float(np.linalg.norm(actual - expected))
        if off > 0.1 * dz:
            raise InputError(folder, f"slices are not evenly spaced: slice {k + 1} of {n} lies {off:.2f} mm "
                             f"from where the mean spacing of {dz:g} mm puts it (missing slices?)")


def write_series(folder: str | Path, image, *, series_uid_seed: int = 0,
                 description: str = "colonmatch synthetic phantom",
                 series_number: int | None = None) -> None:
    """Write a 3D SimpleITK image as an anonymous DICOM series, one file a slice (no real
    patient fields); :func:`colonmatch.io.ct.write_dicom_series` writes a CT volume.

    Args:
        series_uid_seed: makes the study, series and instance UIDs: distinct seeds give
            distinct series, which may share a folder.
        description: SeriesDescription (0008|103e).
        series_number: SeriesNumber (0020|0011); not written when None.
    """
    import SimpleITK as sitk

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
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

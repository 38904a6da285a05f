"""The intrinsics file ``calibrate`` writes: which ``--out`` it may write or replace, and the
writing itself (``calibrate_to_file``, ``convert_intrinsics``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from colonmatch.calib.fit import CalibrationResult, calibrate
from colonmatch.errors import InputError
from colonmatch.io.intrinsics import (
    CameraModel,
    Intrinsics,
    intrinsics_from_json,
    read_intrinsics_record,
    write_intrinsics,
)


def check_out_file(out: str | Path, *, inputs=(), overwrite: bool = False) -> None:
    """Raise InputError unless the file ``out`` may be written: a ``.json`` name, not a folder,
    not an input and not inside an input folder (:func:`colonmatch.io.atomic.check_not_input`),
    in a folder that can be written, and not existing unless ``overwrite``.

    The rule of colonmatch/io/atomic.py for a single file: ``overwrite`` replaces only
    colonmatch's own output, here an intrinsics JSON that ``calibrate`` wrote
    (:func:`is_colonmatch_intrinsics`); any other file (the user's notes, a hand-written
    intrinsics JSON, a link, a device) is never replaced.
    """
    out = Path(out)
    try:
        _check_out_file(out, inputs, overwrite)
    except OSError as exc:          # a name too long for the file system, a loop on the way
        raise InputError(out, f"cannot be written ({exc.strerror or exc}); choose another "
                         "--out") from None


def _check_out_file(out: Path, inputs, overwrite: bool) -> None:
    from colonmatch.io.atomic import check_not_input

    if out.suffix.lower() != ".json":
        raise InputError(out, "--out must name a .json file (the intrinsics JSON)")
    if out.is_dir():
        raise InputError(out, "is a folder; --out names the file to write, e.g. intrinsics.json")
    check_not_input(out, inputs)
    if out.exists() or out.is_symlink():
        if not overwrite:
            raise InputError(out, "exists (pass --overwrite to replace it)")
        if out.is_symlink() or not out.is_file():
            what = "a symbolic link" if out.is_symlink() else "not a regular file"
            raise InputError(out, f"exists and is {what}, not an intrinsics JSON colonmatch "
                             "wrote: --overwrite replaces only that; choose another --out")
        if not is_colonmatch_intrinsics(out):
            raise InputError(out, "exists and is not an intrinsics JSON colonmatch wrote (no "
                             "calibration record in it): --overwrite replaces only that; "
                             "delete it yourself or choose another --out")
    _check_writable(out)


# An intrinsics JSON is a few kilobytes; a larger file is someone else's.
_MAX_OWN_JSON_BYTES = 1 << 20


def is_colonmatch_intrinsics(path: str | Path) -> bool:
    """``path`` is an intrinsics JSON ``calibrate`` wrote: valid intrinsics with the
    ``calibration`` record (an object naming its ``source``) that :func:`calibrate_to_file`
    and :func:`convert_intrinsics` write and a user's own file does not hold."""
    import json

    path = Path(path)
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > _MAX_OWN_JSON_BYTES:
            return False
        d = json.loads(path.read_text(encoding="utf-8"))
        intrinsics_from_json(d, source=path)
    except (OSError, ValueError):           # unreadable, not JSON, not intrinsics (InputError)
        return False
    record = d.get("calibration")
    return isinstance(record, dict) and isinstance(record.get("source"), str)


def _check_writable(out: Path) -> None:
    """Make and remove a probe folder in the nearest existing folder of ``out``: an
    unwritable folder fails here, before any work (a permission bit, a read-only mount or
    /proc and /sys show, for root too; ``os.access`` would not)."""
    import os
    import tempfile

    folder = next((p for p in out.parents if p.exists()), Path("."))
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".colonmatch-", suffix=".probe", dir=folder))
    except OSError as exc:
        raise InputError(out, f"cannot be written: the folder {folder} is not writable "
                         f"({exc.strerror or exc}); choose another --out") from None


def _write(out: str | Path, k: Intrinsics, record: dict) -> None:
    """write_intrinsics, an OS error (a folder made read-only meanwhile, a full disk) as one
    InputError naming ``out``."""
    try:
        write_intrinsics(out, k, calibration=record)
    except OSError as exc:
        raise InputError(out, f"cannot be written ({exc.strerror or exc}); choose another "
                         "--out") from None


def calibrate_to_file(source: str | Path, out: str | Path, *, board: tuple[int, int] | str,
                      square_mm: float, model: CameraModel = "opencv", step: int = 1,
                      max_views: int = 40, overwrite: bool = False,
                      on_frame: Callable[[int, bool], None] | None = None) -> CalibrationResult:
    """:func:`calibrate`, then write ``out`` (intrinsics JSON with its ``calibration`` record)
    atomically. ``out`` is checked first (:func:`check_out_file`): no work is done for an
    output that would be refused."""
    from colonmatch.io.paths import recorded_path

    check_out_file(out, inputs=[source], overwrite=overwrite)
    res = calibrate(source, board=board, square_mm=square_mm, model=model, step=step,
                    max_views=max_views, on_frame=on_frame)
    check_out_file(out, inputs=[source], overwrite=overwrite)
    _write(out, res.intrinsics, res.record(recorded_path(source, Path(out).parent)))
    return res


def convert_intrinsics(src: str | Path, out: str | Path, *, overwrite: bool = False) -> Intrinsics:
    """Convert an OpenCV calibration file (YAML/XML, :func:`read_intrinsics`) into the
    intrinsics JSON; what it says of its fit (RMS, views, board) goes into ``calibration``."""
    from colonmatch.io.paths import recorded_path

    check_out_file(out, inputs=[src], overwrite=overwrite)
    k, record = read_intrinsics_record(src)
    record = {"source": recorded_path(src, Path(out).parent), **record}
    _write(out, k, record)
    return k

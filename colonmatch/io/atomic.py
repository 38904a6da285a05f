"""Write to a temporary name, then rename: no half-written output survives a failure.

This module owns every output folder, and with it the rule that keeps the user's files safe
(docs/formats.md, "Every folder colonmatch writes"):

- an output may not be an input, hold an input or lie inside an input folder (compared as
  resolved paths), with or without ``overwrite``. Inputs are the paths a command reads: files,
  and folders read as a whole (a CTC, reconstruction, DICOM or frames folder). ``run`` reads
  the files it finds in a case folder, not the folder, so ``--out case/result`` is allowed,
  ``--out case`` is not;
- an output whose parent path runs through an existing file is an error naming that file;
- an output is checked before the work: a folder that cannot be written (permissions, a
  read-only mount, /proc), a name the file system cannot hold (NUL, too long) or one that is
  not UTF-8 is an error naming it, as is a full file system while writing. Temporary
  siblings have short names (``.NAME.XXXX.part``, a hash for a long NAME: :func:`temp_glob`),
  so any name the file system takes can be an output;
- an existing non-empty folder is replaced only with ``overwrite``, and only when colonmatch
  wrote it: every folder written here holds :data:`MARKER`. The old folder goes only once the
  new one is complete.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from colonmatch.errors import InputError

MARKER = ".colonmatch"      # one line, "colonmatch COMMAND": which command wrote the folder


def is_colonmatch_dir(path: str | Path) -> bool:
    """``path`` is a folder colonmatch wrote (it holds :data:`MARKER`)."""
    return (Path(path) / MARKER).is_file()


def check_output(path: str | Path, *, inputs: Iterable = (), overwrite: bool = False) -> None:
    """Raise :class:`InputError` unless writing the folder ``path`` is safe (the module's rule).

    Args:
        inputs: the paths the command reads; other objects (arrays, volumes, None) are
            skipped, so an entry function can pass its arguments as they came.
    """
    path = _check_path(path)
    _check_parents(path)
    if path.is_symlink():
        raise InputError(path, "is a symbolic link; give the folder itself as --out")
    if path.exists() and not path.is_dir():
        raise InputError(path, "exists and is not a folder")
    check_not_input(path, inputs)
    if path.is_dir() and any(path.iterdir()):
        if not is_colonmatch_dir(path):
            raise InputError(path, f"exists and is not empty, and is not a colonmatch output (no "
                             f"{MARKER} in it): delete it yourself or choose another --out")
        if not overwrite:
            raise InputError(path, "output folder exists and is not empty (pass --overwrite to "
                             "replace it)")


def check_output_file(path: str | Path, *, inputs: Iterable = ()) -> None:
    """Raise :class:`InputError` unless the file ``path`` can be written (:func:`atomic_path`
    does it): a name the file system takes, in a folder that can be written, not a folder,
    not an input. Call it before the work whose result goes there."""
    path = _check_path(path)
    _check_parents(path)
    if path.is_dir():
        raise InputError(path, "is a folder; give a file name as --out")
    check_not_input(path, inputs)


def check_not_input(path: str | Path, inputs: Iterable = ()) -> None:
    """Raise :class:`InputError` when the output ``path`` (a folder or a file) is an input,
    holds one or lies inside an input folder, compared as resolved paths; non-path
    ``inputs`` (arrays, volumes, None) are skipped."""
    path = Path(path)
    out = _resolved(path)
    for given in inputs:
        if not isinstance(given, (str, os.PathLike)):
            continue
        inp = _resolved(Path(given))
        if out == inp:
            raise InputError(path, f"is the input {given}: writing it would delete the input; "
                             "choose another --out")
        if out in inp.parents:
            raise InputError(path, f"holds the input {given}: writing it would delete the input; "
                             "choose another --out")
        if inp in out.parents:
            raise InputError(path, f"lies inside the input folder {given}, which is being read; "
                             "choose another --out")


def _resolved(path: Path) -> Path:
    """``path.resolve()``; a symbolic link loop on the way is an :class:`InputError` naming
    ``path``."""
    try:
        return path.resolve()
    except (RuntimeError, OSError):       # RuntimeError: pathlib's "Symlink loop"
        raise InputError(path, "cannot be followed: it runs through a loop of symbolic "
                         "links") from None


def _check_path(path: str | Path) -> Path:
    """``path`` as a Path, refused (naming it) when no file system could hold it: a NUL
    byte, a name that is not UTF-8 (OpenCV ends the process on one; the messages and records
    are UTF-8), a name or the whole path longer than the file system allows."""
    text = os.fspath(path)
    if "\0" in text:
        raise InputError(repr(text), "holds a NUL byte, which no file name can; choose another "
                         "--out")
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(ascii(text), "is not valid UTF-8 (a file name OpenCV cannot take); "
                         "choose another --out") from None
    path = Path(text)
    here = _existing_ancestor(path)
    name_max = _pathconf(here, "PC_NAME_MAX", 255)
    for part in path.parts:
        if len(os.fsencode(part)) > name_max:
            raise InputError(path, f"its name {part[:40]}... is {len(os.fsencode(part))} bytes, "
                             f"longer than the file system allows ({name_max}); choose a "
                             "shorter --out")
    path_max = _pathconf(here, "PC_PATH_MAX", 4096)
    if len(os.fsencode(os.path.abspath(path))) >= path_max:
        raise InputError(path, f"is longer than the file system allows ({path_max} bytes as an "
                         "absolute path); choose a shorter --out")
    return path


def _pathconf(folder: Path, name: str, default: int) -> int:
    try:
        return int(os.pathconf(folder, name))
    except (OSError, ValueError, AttributeError):        # not known there (or not POSIX)
        return default


def _existing_ancestor(path: Path) -> Path:
    """``path`` itself or its nearest ancestor that exists (without touching a name that is
    too long: only existing folders are asked)."""
    for candidate in (path, *path.parents):
        try:
            if candidate.exists() or candidate.is_symlink():
                return candidate
        except OSError:             # a name too long, a loop: not an existing ancestor
            continue
    return Path(".")


def _check_parents(path: Path) -> None:
    """The nearest existing ancestor of ``path`` must be a folder colonmatch can write in."""
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(parent, f"is a file, so {path} cannot be made under it; "
                                 "choose another --out")
            _check_writable(path, parent)
            return


def _check_writable(path: Path, folder: Path) -> None:
    """Make and remove a probe folder in ``folder``: a permission bit, a read-only mount or
    a pseudo file system (/proc, /sys) all show, for root too (``os.access`` would not)."""
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".colonmatch-", suffix=".probe", dir=folder))
    except OSError as exc:
        raise _unwritable(path, folder, exc) from None


def _unwritable(path: Path, folder: Path, exc: OSError) -> InputError:
    return InputError(path, f"cannot be written: the folder {folder} is not writable "
                      f"({exc.strerror or exc}); choose another --out")


def _temp_prefix(path: Path) -> str:
    """The start of the names of ``path``'s temporary siblings: ``.NAME.`` for a short name,
    ``.NAME[:24]~HASH.`` for a long one, so that any name the file system takes leaves room
    for the random part and the ``.part`` suffix."""
    name = path.name
    if len(os.fsencode(name)) <= 64:
        return f".{name}."
    import hashlib

    digest = hashlib.sha1(os.fsencode(name)).hexdigest()[:12]
    return f".{name[:24]}~{digest}."


def temp_glob(path: str | Path) -> str:
    """The glob pattern of ``path``'s temporary folders, in its parent (left over by a worker
    that was killed)."""
    return f"{_temp_prefix(Path(path))}*.part"


@contextlib.contextmanager
def _space(path: Path):
    """A full file system (or quota) while writing ``path``'s temporary folder as an
    :class:`InputError` naming ``path``; every other error passes unchanged."""
    try:
        yield
    except OSError as exc:
        if exc.errno not in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
            raise
        raise InputError(path, f"cannot be written: the file system is full ({exc.strerror}); "
                         "free some space or choose another --out") from None


@contextlib.contextmanager
def _making(path: Path):
    """An OSError while making a temporary sibling of ``path`` as an :class:`InputError`."""
    try:
        yield
    except OSError as exc:
        raise _unwritable(path, path.parent, exc) from None


def _mark(folder: Path, command: str | None) -> None:
    (folder / MARKER).write_text(f"colonmatch {command}\n" if command else "colonmatch\n", encoding="utf-8")


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary sibling of ``path``; rename it onto ``path`` only on success."""
    path = _check_path(path)
    check_output_file(path)
    suffixes = "".join(path.suffixes)
    with _making(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path), dir=path.parent,
                                   suffix=".part" + (suffixes if len(suffixes) <= 24 else path.suffix[-24:]))
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        with _space(path):
            yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_dir(path: str | Path, *, overwrite: bool = False, inputs: Iterable = (),
               command: str | None = None) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; it becomes ``path`` only on success.

    :func:`check_output` runs before anything is made (and again before the rename), so an
    input or a folder colonmatch did not write is never replaced. The result holds
    :data:`MARKER` naming ``command``.
    """
    path = _check_path(path)
    inputs = tuple(inputs)
    check_output(path, inputs=inputs, overwrite=overwrite)
    with _making(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=_temp_prefix(path), suffix=".part", dir=path.parent))
    old = None
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
        with _space(path):
            _mark(tmp, command)
            yield tmp
        check_output(path, inputs=inputs, overwrite=overwrite)
        if path.exists():
            # Set the old folder aside first: at every instant one complete folder is there.
            old = Path(tempfile.mkdtemp(prefix=_temp_prefix(path), suffix=".old", dir=path.parent))
            os.replace(path, old)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        if old is not None:
            if not path.exists() and old.exists():
                os.replace(old, path)           # the rename failed: put the old one back
            shutil.rmtree(old, ignore_errors=True)


def resumable_dir(path: str | Path, *, inputs: Iterable = (), command: str | None = None) -> Path:
    """Make (or reuse) a folder that commands add to over several calls, as a batch does.

    The same rule as :func:`atomic_dir`, but an existing colonmatch folder is kept, not
    replaced, unless its :data:`MARKER` names another command (a refusal); a missing one is
    written.
    """
    path = _check_path(path)
    check_output(path, inputs=inputs, overwrite=True)
    if command and is_colonmatch_dir(path):
        # Another command's folder (a CTC, a run) is not one to add to: its files would mix.
        words = (path / MARKER).read_text(encoding="utf-8", errors="replace").split()
        if len(words) > 1 and words[1] != command:
            raise InputError(path, f"is a folder `colonmatch {words[1][:40]}` wrote, not a "
                             f"{command} folder: choose another --out")
    with _making(path):
        path.mkdir(parents=True, exist_ok=True)
    if not is_colonmatch_dir(path):
        _mark(path, command)
    return path

"""Write to a temporary name, then rename: no half-written output survives a failure.

This module owns every output folder, and with it the rule that keeps the user's files safe
(docs/formats.md, "Every folder colonmatch writes"):

- an output may not be an input, hold an input or lie inside an input folder (compared as
  resolved paths), with or without ``overwrite``. Inputs are the paths a command reads: files,
  and folders read as a whole (a CTC, reconstruction, DICOM or frames folder). ``run`` reads
  the files it finds in a case folder, not the folder, so ``--out case/result`` is allowed,
  ``--out case`` is not;
- an output whose parent path runs through an existing file is an error naming that file;
- an existing non-empty folder is replaced only with ``overwrite``, and only when colonmatch
  wrote it: every folder written here holds :data:`MARKER`. The old folder goes only once the
  new one is complete.
"""

from __future__ import annotations

import contextlib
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
    path = Path(path)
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


def check_not_input(path: str | Path, inputs: Iterable = ()) -> None:
    """Raise :class:`InputError` when the output ``path`` (a folder or a file) is an input,
    holds one or lies inside an input folder, compared as resolved paths; non-path
    ``inputs`` (arrays, volumes, None) are skipped."""
    path = Path(path)
    out = path.resolve()
    for given in inputs:
        if not isinstance(given, (str, os.PathLike)):
            continue
        inp = Path(given).resolve()
        if out == inp:
            raise InputError(path, f"is the input {given}: writing it would delete the input; "
                             "choose another --out")
        if out in inp.parents:
            raise InputError(path, f"holds the input {given}: writing it would delete the input; "
                             "choose another --out")
        if inp in out.parents:
            raise InputError(path, f"lies inside the input folder {given}, which is being read; "
                             "choose another --out")


def _check_parents(path: Path) -> None:
    """The nearest existing ancestor of ``path`` must be a folder."""
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(parent, f"is a file, so {path} cannot be made under it; "
                                 "choose another --out")
            return


def _mark(folder: Path, command: str | None) -> None:
    (folder / MARKER).write_text(f"colonmatch {command}\n" if command else "colonmatch\n", encoding="utf-8")


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary sibling of ``path``; rename it onto ``path`` only on success."""
    path = Path(path)
    _check_parents(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part" + "".join(path.suffixes),
                               dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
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
    path = Path(path)
    inputs = tuple(inputs)
    check_output(path, inputs=inputs, overwrite=overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent))
    old = None
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
        _mark(tmp, command)
        yield tmp
        check_output(path, inputs=inputs, overwrite=overwrite)
        if path.exists():
            # Set the old folder aside first: at every instant one complete folder is there.
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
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
    replaced; a missing :data:`MARKER` is written.
    """
    path = Path(path)
    check_output(path, inputs=inputs, overwrite=True)
    path.mkdir(parents=True, exist_ok=True)
    if not is_colonmatch_dir(path):
        _mark(path, command)
    return path

"""The ``colonmatch`` command line: thin commands over the library (docs/design.md's contract).

Each command lives in its own module and imports its heavy dependencies inside the command.
Bad input raises :class:`colonmatch.errors.InputError`; here it becomes one line on stderr
and exit status 2.
"""

from __future__ import annotations

import errno
import sys

import typer

from colonmatch.cli.app import app
from colonmatch.errors import InputError


def _register() -> None:
    from colonmatch.cli import calibrate, crop, ctc, phantom, reconstruct, run, score, view  # noqa: F401

    del calibrate, crop, ctc, phantom, reconstruct, run, score, view


class _Interrupted(BaseException):
    """SIGINT or SIGTERM, raised in the main thread. Not a KeyboardInterrupt, which click
    would swallow; not an Exception, which a stage's error handling might."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


# OSErrors that are the path's fault, not the machine's.
_PATH_ERRORS = {errno.ENAMETOOLONG: "the name is longer than the file system allows",
                errno.ELOOP: "cannot be followed: it runs through a loop of symbolic links"}


def _interrupt(signum, frame) -> None:
    raise _Interrupted(signum)


def main() -> None:
    """Run the command line; bad input exits 2, a signal 128 + its number (130, 143).

    SIGTERM stops as Ctrl-C does: the exception unwinds through the ``atomic_dir`` context
    managers, which remove their temporary folders, so nothing is left behind.
    """
    import os
    import signal
    import threading

    # FFmpeg's demuxer messages ("moov atom not found") on stderr would bury the one error
    # line: the error names the file and says what is wrong.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")     # AV_LOG_QUIET
    _register()
    previous = ({s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
                if threading.current_thread() is threading.main_thread() else {})
    try:
        app()
    except InputError as exc:
        typer.secho(f"error: {exc}", err=True, fg=typer.colors.RED)
        sys.exit(2)
    except OSError as exc:
        # A path no file system takes, wherever it is opened: one line naming it.
        why = _PATH_ERRORS.get(exc.errno)
        if why is None or exc.filename is None:
            raise
        typer.secho(f"error: {exc.filename}: {why}", err=True, fg=typer.colors.RED)
        sys.exit(2)
    except _Interrupted as exc:
        typer.secho("interrupted: nothing written", err=True, fg=typer.colors.RED)
        sys.exit(128 + exc.signum)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


if __name__ == "__main__":
    main()

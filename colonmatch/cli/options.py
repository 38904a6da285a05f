"""Options every heavy command shares, spelled once: ``--overwrite`` and ``--workers``."""

from __future__ import annotations

import typer


def overwrite_option(what: str = "OUT") -> bool:
    return typer.Option(False, "--overwrite",
                        help=f"Replace {what} if it is a colonmatch output (never an input).")


def workers_option(what: str) -> int | None:
    """``--workers N``; left out (None), the library takes the machine's cores."""
    return typer.Option(None, "--workers", metavar="N", show_default="the machine's cores",
                        help=f"Threads for {what}; the results are the same bytes whatever N.")

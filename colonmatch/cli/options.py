"""Options every heavy command shares, spelled once: ``--overwrite`` and ``--workers``."""

from __future__ import annotations

import os

import typer


def machine_cores() -> int:
    """The cores this process may run on (a cluster job's share, not the whole node)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:          # not Linux
        return os.cpu_count() or 1


def workers_or_cores(workers: int | None) -> int:
    """``--workers`` as given, or the machine's cores when it was left out."""
    return machine_cores() if workers is None else workers


def overwrite_option(what: str = "OUT") -> bool:
    return typer.Option(False, "--overwrite",
                        help=f"Replace {what} if it is a colonmatch output (never an input).")


def workers_option(what: str) -> int | None:
    return typer.Option(None, "--workers", metavar="N", show_default="the machine's cores",
                        help=f"Threads for {what}; the results are the same bytes whatever N.")

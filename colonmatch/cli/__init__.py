"""The ``colonmatch`` command line: thin commands over the library (DESIGN.md's contract).

Each command lives in its own module and imports its heavy dependencies inside the command.
Bad input raises :class:`colonmatch.errors.InputError`; here it becomes one line on stderr
and exit status 2.
"""

from __future__ import annotations

import sys

import typer

from colonmatch.errors import InputError

app = typer.Typer(
    name="colonmatch",
    help="Match polyps seen in optical colonoscopy to CT colonography (Roth et al., SPIE 2014).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _register() -> None:
    from colonmatch.cli import crop, ctc, phantom, reconstruct, run, score, view  # noqa: F401

    del crop, ctc, phantom, reconstruct, run, score, view


def main() -> None:
    _register()
    try:
        app()
    except InputError as exc:
        typer.secho(f"error: {exc}", err=True, fg=typer.colors.RED)
        sys.exit(2)


if __name__ == "__main__":
    main()

"""The ``colonmatch`` Typer app and its root options; each command module registers on it."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="colonmatch",
    help="Match polyps seen in optical colonoscopy to CT colonography (Roth et al., SPIE 2014).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        from colonmatch import __version__

        typer.echo(f"colonmatch {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    """Match polyps seen in optical colonoscopy to CT colonography (Roth et al., SPIE 2014)."""

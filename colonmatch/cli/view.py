"""`colonmatch view DIR`: the σ heatmap of a result folder in the browser (the viser viewer)."""

from __future__ import annotations

from pathlib import Path

import typer

from colonmatch.cli import app


@app.command("view")
def view(
    result: Path = typer.Argument(..., help="Result folder (ctc/, score/, recon/) or its score/ folder."),
    host: str = typer.Option("127.0.0.1", "--host", help="Interface to listen on (0.0.0.0: every one)."),
    port: int = typer.Option(8080, "--port", help="TCP port (the next free one if taken; 0: any)."),
) -> None:
    """Serve the σ heatmap over the colon, the ranked patches and the paper's figures."""
    from viewer import serve

    viewer = serve(result, host=host, port=port, block=False)
    d = viewer.data
    typer.echo(f"{len(d.centers_mm)} patches, {len(d.vertices)} vertices, methods "
               f"{', '.join(d.method_names)}; ready in {viewer.open_time_s:.1f} s")
    for note in d.notes:
        typer.echo(f"note: {note}")
    typer.echo(f"open {viewer.url}  (Ctrl-C stops)")
    viewer.wait()

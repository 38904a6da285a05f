"""`colonmatch view DIR`: the σ heatmap of a result (or batch) folder in the browser (viser)."""

from __future__ import annotations

from pathlib import Path

import typer

from colonmatch.cli.app import app


@app.command("view")
def view(
    result: Path = typer.Argument(..., help="Result folder (ctc/, score/, recon/) or its score/ "
                                  "folder, or a batch folder (results.csv, cases/)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Interface to listen on (0.0.0.0: every one)."),
    port: int = typer.Option(8080, "--port", help="TCP port (the next free one if taken; 0: any)."),
    allow_origin: list[str] = typer.Option(
        [], "--allow-origin", metavar="URL",
        help="Also let pages at this origin (scheme://host:port, as the address bar shows it) "
             "connect: an SSH tunnel's or a proxy's address. Repeatable."),
    token: bool = typer.Option(
        False, "--token", help="Require a secret in the URL (printed), as Jupyter does: for "
                               "--host 0.0.0.0 or a machine shared with others."),
) -> None:
    """Serve the σ heatmap over the colon, the ranked patches and the paper's figures.

    A batch folder (`colonmatch batch --out`) opens with its results table; its cases are
    shown one at a time. Each case's Review panel saves a verdict to its review.json.

    Only pages from the viewer's own address (and --allow-origin) may connect.
    """
    from colonmatch.errors import InputError
    from colonmatch.viewer import serve
    from colonmatch.viewer.access import check_host, new_token
    from colonmatch.viewer.panels import one_line as shown  # what files say, as plain text

    if not 0 <= port <= 65535:
        raise InputError("--port", f"must be 0-65535 (0: any free port), got {port}")
    check_host(host)

    viewer = serve(result, host=host, port=port, block=False, allow_origins=allow_origin,
                   token=new_token() if token else None)
    batch = getattr(viewer, "batch", None)
    if batch is not None:
        failed = [c for c in batch.cases if c.status != "ok"]
        typer.echo(f"batch {shown(batch.root.name)}: {len(batch.cases)} cases "
                   f"({len(batch.viewable)} to show, {len(failed)} failed), methods "
                   f"{shown(', '.join(batch.methods)) or 'none'}; "
                   f"ready in {viewer.open_time_s:.1f} s")
        for c in batch.cases:
            if c.result_dir is None:
                typer.echo(f"note: {shown(c.key)} not shown: {shown(c.reason)}")
        typer.echo(f"showing {shown(viewer.current or 'no case')}: choose others in the Batch panel")
    d = viewer.data
    if d is not None:
        ready = "" if batch is not None else f"; ready in {viewer.open_time_s:.1f} s"
        typer.echo(f"{len(d.centers_mm)} patches, {len(d.vertices)} vertices, methods "
                   f"{shown(', '.join(d.method_names))}{ready}")
        for note in d.notes:
            typer.echo(f"note: {shown(note)}")
    if host not in ("127.0.0.1", "localhost", "::1"):
        if not token:
            typer.echo(f"note: listening on {host}: any program that reaches port {viewer.port} "
                       "can download the result; --token requires a secret")
        if host in ("0.0.0.0", "::", ""):
            typer.echo(f"note: a browser on another machine opens the URL below with this "
                       f"machine's address for 127.0.0.1{' (both)' if token else ''}, and needs "
                       f"--allow-origin http://THAT-ADDRESS:{viewer.port}")
    typer.echo(f"open {viewer.url}  (Ctrl-C stops)")
    viewer.wait()

"""`colonmatch score CLOUD CTC_DIR --out DIR [--method NAME ...]`: sigma of every patch."""

from __future__ import annotations

from pathlib import Path

import typer

from colonmatch.cli.app import app
from colonmatch.cli.options import (
    config_option,
    overwrite_option,
    refuse_with_config,
    workers_option,
)


@app.command("score")
def score_command(
    ctx: typer.Context,
    cloud: Path = typer.Argument(..., help="OC point cloud (.ply/.pcd/.xyz), any frame and scale."),
    ctc_dir: Path = typer.Argument(..., help="CTC folder written by `colonmatch ctc`."),
    out: Path = typer.Option(..., "--out", help="Score folder to write."),
    method: list[str] = typer.Option(None, "--method",
                                     help="matcher, cpd, pycpd, icp-point, icp-plane, gicp "
                                          "(repeat; default: matcher and cpd)."),
    metric: bool = typer.Option(False, "--metric", help="The cloud is in mm: keep scale 1."),
    cameras: Path = typer.Option(None, "--cameras", help="TUM poses of the frames the cloud "
                                 "came from, in its frame (reconstruct's poses.txt): the "
                                 "matcher keeps the registered scope inside the colon."),
    seed: int = typer.Option(0, "--seed"),
    config: Path | None = config_option("summary.json", "--config OLD_SCORE/summary.json"),
    workers: int | None = workers_option("the registrations"),
    overwrite: bool = overwrite_option("--out"),
) -> None:
    """Register CLOUD to every CTC patch with each method; write scores.csv, transforms.npz,
    summary.json.

    With --config OLD_SCORE/summary.json the methods and their settings (scale rule and seed
    included) are those that score folder records; --method, --metric and --seed are refused
    with it.
    """
    import dataclasses

    from colonmatch.registration.settings import ScoreSettings, resolve_score_settings
    from colonmatch.scoring import DEFAULT_METHODS, score_to_dir
    from colonmatch.scoring.answers import describe, summarise_table

    if config is not None:
        refuse_with_config(ctx, allowed=("out", "cameras", "workers", "overwrite"))
        methods, s = _recorded(config)
        s = dataclasses.replace(s, workers=workers, progress=True)
    else:
        methods = tuple(method or DEFAULT_METHODS)
        s = resolve_score_settings(ScoreSettings(seed=seed, workers=workers), metric=metric)
    table = score_to_dir(cloud, ctc_dir, out, methods=methods, cameras=cameras,
                         overwrite=overwrite, settings=s)
    for name, summ in summarise_table(table).items():
        typer.echo(f"{name:10s} {describe(summ)}")
    typer.echo(f"wrote {out}")


def _recorded(config: Path):
    """The methods a score folder's summary.json records, and their one ScoreSettings."""
    from colonmatch.errors import InputError
    from colonmatch.scoring import load_score_settings

    recorded = load_score_settings(config)
    first = next(iter(recorded.values()))
    if any(s != first for s in recorded.values()):
        raise InputError(config, "its methods were scored with different settings (one was "
                         "rescored): --config takes one set; give the options instead")
    return tuple(recorded), first

"""`colonmatch run CASE --out DIR` and `colonmatch demo`: the whole pipeline."""

from __future__ import annotations

from pathlib import Path

import typer

from colonmatch.cli.app import app
from colonmatch.cli.options import (
    config_option,
    frame_bound,
    overwrite_option,
    pose_format_option,
    pose_gap_option,
    pose_offset_option,
    pose_source,
    pose_units_option,
    refuse_with_config,
    scan_settings,
    sensor_cam_option,
    workers_option,
)

RECORD_PATHS_HELP = ("Name the inputs by absolute paths in the results (run.json, the "
                     "report, reconstruction.json). Off by default: input paths often hold a "
                     "patient's name, so the results name them relative to the result folder, "
                     "or by name.")


def _print_ranking(result) -> None:
    typer.echo("")
    typer.echo(f"{'method':<10} {'answer':<40} {'best patch':>10} {'label':<7} "
               f"{'correct rank':>12} {'σ correct (mm)':>14} {'wrong/correct polyp':>19}")
    for f in result.figures:
        v = result.summary[f.method].verdict
        ratio = "–" if f.ratio_other_polyp is None else f"{f.ratio_other_polyp:.2f}"
        sc = "–" if f.sigma_correct_mm is None else f"{f.sigma_correct_mm:.3f}"
        rank = "–" if f.correct_rank is None else str(f.correct_rank)
        typer.echo(f"{f.method:<10} {v.text:<40} {f.best_patch:>10} {f.best_label:<7} "
                   f"{rank:>12} {sc:>14} {ratio:>19}")
    typer.echo(f"\nreport: {result.report_md}")
    typer.echo(f"viewer: colonmatch view {result.out_dir}")


@app.command("run")
def run(
    ctx: typer.Context,
    case: Path = typer.Argument(..., help="Case folder (ct.nii.gz, video.mp4 or frames/, intrinsics.json, ...)."),
    out: Path = typer.Option(..., "--out", help="Result folder to create."),
    poses: str = typer.Option("auto", help="auto (trajectory.txt if present, else track), track, gt, or a TUM file or COLMAP model."),
    poses_format: str = pose_format_option(),
    poses_units: str = pose_units_option(),
    T_sensor_cam: Path | None = sensor_cam_option(),
    poses_time_offset: float = pose_offset_option(),
    max_pose_gap: float = pose_gap_option(),
    series: str | None = typer.Option(None, "--series", help="The CT series of a DICOM folder "
                                      "holding several: UID, a unique prefix, number or #K "
                                      "(`colonmatch ctc FOLDER --list-series`)."),
    start: float | None = typer.Option(None, "--start", help="First frame at this time, seconds."),
    end: float | None = typer.Option(None, "--end", help="Frames before this time, seconds."),
    step: int = typer.Option(1, "--step", help="Every STEP-th frame of the range."),
    scan: str = typer.Option("interlaced", "--scan", help="interlaced (the paper), progressive or auto."),
    method: list[str] = typer.Option(None, "--method", help="Scoring methods (default: all but pycpd)."),
    config: Path | None = config_option("run.json", "--config OLD_RESULT/run.json"),
    overwrite: bool = overwrite_option(),
    workers: int | None = workers_option("the plane sweep and the scoring"),
    record_paths: bool = typer.Option(False, "--record-paths", help=RECORD_PATHS_HELP),
) -> None:
    """Run the whole pipeline on one case: CTC patches, OC reconstruction, scoring, report.

    With --config OLD_RESULT/run.json the run takes every setting from that record, so the
    same case gives the same scores.csv; the pose, frame, --series and --method options are
    refused with it. A pose file is found again when it lay in the case folder, or when the
    old run recorded absolute paths (--record-paths).
    """
    import dataclasses

    from colonmatch.run import RunSettings, run_case

    if config is not None:
        from colonmatch.run.record import load_run_record

        refuse_with_config(ctx, allowed=("out", "overwrite", "workers", "record_paths"))
        settings = load_run_record(config).settings.with_workers(workers)
        result = run_case(case, out, settings=settings, overwrite=overwrite,
                          record_paths=record_paths, echo=typer.echo)
        _print_ranking(result)
        return
    # The pose options are checked here, as `reconstruct` checks them (the path is the case's).
    source = pose_source(Path("poses"), fmt=poses_format, units=poses_units,
                         T_sensor_cam=T_sensor_cam, offset_s=poses_time_offset,
                         max_gap_s=max_pose_gap)
    settings = RunSettings(poses=poses, poses_format=poses_format, poses_units=poses_units,
                           T_sensor_cam=source.T_sensor_cam, poses_time_offset_s=poses_time_offset,
                           max_pose_gap_s=max_pose_gap, series=series).with_workers(workers)
    frames = settings.recon.frames
    frames = dataclasses.replace(frames, **scan_settings(scan, False, False, frames),
                                 start=frame_bound("start", start, None),
                                 end=frame_bound("end", end, None), step=step)
    settings = dataclasses.replace(settings, recon=dataclasses.replace(settings.recon,
                                                                        frames=frames))
    if method:
        settings = dataclasses.replace(settings, methods=tuple(method))
    result = run_case(case, out, settings=settings, overwrite=overwrite,
                      record_paths=record_paths, echo=typer.echo)
    _print_ranking(result)


@app.command("demo")
def demo(
    out: Path = typer.Option(Path("demo_out"), "--out", help="Folder for the phantom and the result."),
    seed: int = typer.Option(0, help="Phantom seed."),
    poses: str = typer.Option("track", help="track (from the video, as the paper did), gt (the phantom's true poses: an oracle), or auto."),
    workers: int | None = workers_option("the plane sweep and the scoring"),
    size: str = typer.Option(None, help="Video size WIDTHxHEIGHT (default the paper's 1920x540)."),
    frames: int = typer.Option(None, help="Video frames (default 48)."),
    overwrite: bool = overwrite_option(),
    record_paths: bool = typer.Option(False, "--record-paths", help=RECORD_PATHS_HELP),
) -> None:
    """The main job end to end: a `paper` phantom, then `run` on it, then the report."""
    from colonmatch.cli.phantom import _parse_size
    from colonmatch.run.demo import run_demo

    overrides = _parse_size(size)
    if frames is not None:
        overrides["n_frames"] = frames
    _print_ranking(run_demo(out, seed=seed, poses=poses, phantom=overrides, overwrite=overwrite,
                            record_paths=record_paths, workers=workers, echo=typer.echo))


@app.command("batch")
def batch(
    cases: list[Path] = typer.Argument(..., help="Case folders."),
    out: Path = typer.Option(..., "--out", help="Batch folder (resumable: finished cases are kept)."),
    poses: list[str] = typer.Option(["track"], "--poses", help="Pose modes to run each case with (track: from the video, gt: the case's ground truth as an oracle, auto)."),
    method: list[str] = typer.Option(None, "--method", help="Scoring methods (default: all but pycpd)."),
    scheduler: str = typer.Option(None, help="Address of an existing Dask scheduler."),
    processes: int = typer.Option(1, "--processes", metavar="N",
                                  help="Local Dask worker processes, one case at a time each."),
    workers: int | None = workers_option("each case's plane sweep and scoring"),
    rescore: list[str] = typer.Option(None, "--rescore", help="Methods to score again in finished "
                                      "cases (after changing them); reconstruction and CTC are kept."),
    record_paths: bool = typer.Option(False, "--record-paths", help=RECORD_PATHS_HELP),
) -> None:
    """Score many cases × pose modes × methods on Dask into one resumable table.

    Exits 1 when a case failed (one line each on stderr; tracebacks in batch.log), 2 on bad
    arguments, before any case runs.
    """
    from colonmatch.run.batch import run_batch
    from colonmatch.run.settings import RUN_METHODS, RunSettings

    # --workers left out: the library's own settings (each case on the machine's cores).
    threads = {} if workers is None else {"settings": RunSettings().with_workers(workers)}
    r = run_batch(cases, out, poses=poses, methods=tuple(method) if method else RUN_METHODS,
                  scheduler=scheduler, processes=processes, rescore=tuple(rescore or ()),
                  record_paths=record_paths, **threads)
    typer.echo(f"{r.n_done} run, {r.n_skipped} already done, {r.n_failed} failed → {r.table}")
    if r.failures:
        for f in r.failures:
            typer.secho(f"error: {f.case} (poses {f.poses}): {f.reason}", err=True,
                        fg=typer.colors.RED)
        typer.secho(f"tracebacks: {r.log}", err=True)
        raise typer.Exit(1)

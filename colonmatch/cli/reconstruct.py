"""`colonmatch reconstruct`: dense OC reconstruction (tracking, plane sweep, fusion)."""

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

# What --config leaves to the command line: the inputs and how they are read, where the
# result goes, and the threads (the same bytes whatever their number).
CONFIG_ALLOWED = ("intrinsics", "out", "poses", "poses_format", "poses_units", "T_sensor_cam",
                  "poses_time_offset", "max_pose_gap", "mask", "workers", "overwrite",
                  "record_paths")


@app.command("reconstruct")
def reconstruct_cmd(
    ctx: typer.Context,
    frames: Path = typer.Argument(..., help="Video file or folder of images, in order."),
    intrinsics: Path = typer.Option(..., "--intrinsics", help="Intrinsics JSON (full frame)."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    poses: Path | None = typer.Option(None, "--poses",
                                      help="TUM trajectory (T_world_cam, or the sensor's with "
                                           "--T-sensor-cam; interpolated to the frame times) or "
                                           "a COLMAP model; omit to track."),
    poses_format: str = pose_format_option(),
    poses_units: str = pose_units_option(),
    T_sensor_cam: Path | None = sensor_cam_option(),
    poses_time_offset: float = pose_offset_option(),
    max_pose_gap: float = pose_gap_option(),
    views: int = typer.Option(32, "--views", help="Views per depth map (paper: up to 32)."),
    planes: int = typer.Option(64, "--planes", help="Depth planes, uniform in inverse depth."),
    depth_range: tuple[float, float] | None = typer.Option(
        None, "--depth-range", help="MIN MAX depth; estimated from tracked points if omitted."),
    cost: str = typer.Option("zncc", "--cost", help="zncc (robust to the moving light) or variance (paper, eq. 1-2)."),
    scan: str = typer.Option(
        "interlaced", "--scan", help="interlaced (the paper: the upper field, then half "
        "width), progressive (full frames, half size) or auto (detect the combing of "
        "interlaced video in the first frames)."),
    progressive: bool = typer.Option(False, "--progressive", help="Same as --scan progressive."),
    full_size: bool = typer.Option(False, "--full-size",
                                   help="No resize (the field of interlaced video is kept)."),
    start: float | None = typer.Option(None, "--start", help="First frame at this time, in "
                                       "seconds of the video (frames from START on)."),
    end: float | None = typer.Option(None, "--end", help="Frames before this time, seconds."),
    start_frame: int | None = typer.Option(None, "--start-frame",
                                           help="First frame by index (0 = the first)."),
    end_frame: int | None = typer.Option(None, "--end-frame",
                                         help="Frames before this index (excluded)."),
    step: int = typer.Option(1, "--step", help="Every STEP-th frame of the range."),
    mask: Path | None = typer.Option(
        None, "--mask", help="Mask image, white = valid, black = masked (the scope's border, "
        "overlay text), of the full or the processed frame size; replaces the detection."),
    detect_mask: bool = typer.Option(True, "--detect-mask/--no-detect-mask",
                                     help="Find and mask the dark border and static overlay."),
    stride: int = typer.Option(4, "--stride", help="A depth map every STRIDE frames."),
    seed: int = typer.Option(0, "--seed"),
    workers: int | None = workers_option("the plane sweep"),
    overwrite: bool = overwrite_option("--out"),
    record_paths: bool = typer.Option(
        False, "--record-paths", help="Name FRAMES and --poses by absolute paths in "
        "reconstruction.json (by default relative to --out, or by name: input paths often "
        "hold a patient's name)."),
    config: Path | None = config_option("reconstruction.json",
                                        "--config OLD_RECON/reconstruction.json"),
) -> None:
    """Reconstruct the colon wall seen in FRAMES as cloud.ply, poses.txt and depth maps.

    With --config OLD_RECON/reconstruction.json (or the folder) the reconstruction takes
    every setting from that record, so the same inputs give the same cloud.ply and
    poses.txt; the options that change a setting (views, planes, range, cost, scan, frame
    range, mask detection, stride, seed) are refused with it.
    """
    import dataclasses

    from colonmatch.recon import ReconSettings, SweepSettings, reconstruct

    if config is not None:
        from colonmatch.recon.record import load_recon_settings

        refuse_with_config(ctx, allowed=CONFIG_ALLOWED)
        recorded = load_recon_settings(config)
        settings = dataclasses.replace(recorded, sweep=dataclasses.replace(recorded.sweep,
                                                                           threads=workers))
    else:
        base = ReconSettings()
        fset = dataclasses.replace(
            base.frames, **scan_settings(scan, progressive, full_size, base.frames),
            start=frame_bound("start", start, start_frame),
            end=frame_bound("end", end, end_frame), step=step, detect_mask=detect_mask)
        settings = dataclasses.replace(
            base, frames=fset, ref_stride=stride, seed=seed,
            sweep=SweepSettings(n_views=views, n_planes=planes, cost=cost,
                                depth_range=tuple(depth_range) if depth_range else None,
                                threads=workers))
    source = pose_source(poses, fmt=poses_format, units=poses_units, T_sensor_cam=T_sensor_cam,
                         offset_s=poses_time_offset, max_gap_s=max_pose_gap)
    res = reconstruct(frames, intrinsics, out, poses=source, mask=mask, settings=settings,
                      overwrite=overwrite, record_paths=record_paths)
    valid = [float((~_nan(d)).mean()) for d in res.depth.values()]
    typer.echo(f"{len(res.cloud.points)} points from {len(res.depth)} depth maps "
               f"({100 * sum(valid) / len(valid):.0f} % of pixels with depth), "
               f"depth range {res.depth_range[0]:.3g}–{res.depth_range[1]:.3g}, "
               f"poses {'tracked (scale free)' if res.tracked else 'given'}")
    if source is not None:
        from colonmatch.recon.record import load_recon_record

        p = load_recon_record(res.out_dir).pose_input
        gap = p.max_interp_gap_s
        typer.echo(f"poses {p.how} ({p.format}"
                   + ("" if gap is None else f", longest sample gap {1000 * gap:.1f} ms") + ")")
    if res.mask is not None and res.mask.method != "off":
        typer.echo(f"mask ({res.mask.method}): {100 * res.mask.fraction:.1f} % of pixels "
                   f"(border {100 * res.mask.border_fraction:.1f} %, overlay "
                   f"{100 * res.mask.overlay_fraction:.1f} %)")
    typer.echo("timings: " + ", ".join(f"{k} {v:.1f} s" for k, v in res.timings_s.items()))
    typer.echo(f"wrote {res.out_dir}/cloud.ply, poses.txt, depth/, reconstruction.json")


def _nan(d):
    import numpy as np

    return np.isnan(d)

"""`colonmatch reconstruct`: dense OC reconstruction (tracking, plane sweep, fusion)."""

from __future__ import annotations

from pathlib import Path

import typer

from colonmatch.cli import app


@app.command("reconstruct")
def reconstruct_cmd(
    frames: Path = typer.Argument(..., help="Video file or folder of images, in order."),
    intrinsics: Path = typer.Option(..., "--intrinsics", help="Intrinsics JSON (full frame)."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    poses: Path | None = typer.Option(None, "--poses",
                                      help="TUM T_world_cam per frame; omit to track."),
    views: int = typer.Option(32, "--views", help="Views per depth map (paper: up to 32)."),
    planes: int = typer.Option(64, "--planes", help="Depth planes, uniform in inverse depth."),
    depth_range: tuple[float, float] | None = typer.Option(
        None, "--depth-range", help="MIN MAX depth; estimated from tracked points if omitted."),
    cost: str = typer.Option("zncc", "--cost", help="zncc (robust to the moving light) or variance (paper, eq. 1-2)."),
    progressive: bool = typer.Option(False, "--progressive",
                                     help="Frames are not interlaced: keep full frames, "
                                          "half size."),
    stride: int = typer.Option(4, "--stride", help="A depth map every STRIDE frames."),
    seed: int = typer.Option(0, "--seed"),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a non-empty --out."),
    record_paths: bool = typer.Option(
        False, "--record-paths", help="Name FRAMES and --poses by absolute paths in "
        "reconstruction.json (by default relative to --out, or by name: input paths often "
        "hold a patient's name)."),
) -> None:
    """Reconstruct the colon wall seen in FRAMES as cloud.ply, poses.txt and depth maps."""
    import dataclasses

    from colonmatch.recon import ReconSettings, SweepSettings, reconstruct
    from colonmatch.recon.frames import FrameSettings

    base = ReconSettings()
    fset = (FrameSettings(upper_field=False, scale=(0.5, 0.5)) if progressive
            else base.frames)
    settings = dataclasses.replace(
        base, frames=fset, ref_stride=stride, seed=seed,
        sweep=SweepSettings(n_views=views, n_planes=planes, cost=cost,
                            depth_range=tuple(depth_range) if depth_range else None))
    res = reconstruct(frames, intrinsics, out, poses=poses, settings=settings,
                      overwrite=overwrite, record_paths=record_paths)
    valid = [float((~_nan(d)).mean()) for d in res.depth.values()]
    typer.echo(f"{len(res.cloud.points)} points from {len(res.depth)} depth maps "
               f"({100 * sum(valid) / len(valid):.0f} % of pixels with depth), "
               f"depth range {res.depth_range[0]:.3g}–{res.depth_range[1]:.3g}, "
               f"poses {'tracked (scale free)' if res.tracked else 'given'}")
    typer.echo("timings: " + ", ".join(f"{k} {v:.1f} s" for k, v in res.timings_s.items()))
    typer.echo(f"wrote {res.out_dir}/cloud.ply, poses.txt, depth/, reconstruction.json")


def _nan(d):
    import numpy as np

    return np.isnan(d)

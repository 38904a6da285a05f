"""`colonmatch phantom OUT`: generate a synthetic case with known truth."""

from __future__ import annotations

from pathlib import Path

import typer

from colonmatch.cli.app import app
from colonmatch.cli.options import overwrite_option
from colonmatch.errors import InputError

MAX_SIDE_PX = 8192      # a larger frame would not fit the renderer's buffers in memory


def _parse_size(size: str | None) -> dict:
    if size is None:
        return {}
    try:
        w, h = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise InputError("--size", f"expected WIDTHxHEIGHT, got {size!r}") from None
    if max(w, h) > MAX_SIDE_PX:
        raise InputError("--size", f"{w}x{h}: each side is at most {MAX_SIDE_PX} pixels (8K "
                         "video is 7680x4320)")
    return {"width": w, "height": h}


@app.command("phantom")
def phantom(
    out: Path = typer.Argument(..., help="Case folder to create."),
    seed: int = typer.Option(0, help="Random seed; the same seed gives the same bytes."),
    preset: str = typer.Option("paper", help="paper (the paper's phantom) or random."),
    size: str = typer.Option(None, help="Frame size WIDTHxHEIGHT (default 1920x540)."),
    frames: int = typer.Option(None, help="Number of video frames (default 48)."),
    camera: str = typer.Option(None, help="pinhole or fisheye (default: the preset's)."),
    progressive: bool = typer.Option(False, help="Progressive instead of interlaced video."),
    fold_sweep: bool = typer.Option(False, help="Sweep around a fold, no polyp in view (the negative case)."),
    dicom: bool = typer.Option(False, help="Also write the CT as a DICOM series in ct_dicom/."),
    overwrite: bool = overwrite_option(),
) -> None:
    """Generate a colon phantom: CT, printed wall (STL), painted-wall video, ground truth."""
    from colonmatch.phantom import make_phantom

    overrides = _parse_size(size)
    if frames is not None:
        overrides["n_frames"] = frames
    if camera is not None:
        if camera not in ("pinhole", "fisheye"):
            raise InputError("--camera", f"unknown model {camera!r}; valid: pinhole, fisheye")
        overrides["camera_model"] = camera
    if progressive:
        overrides["interlaced"] = False
    if dicom:
        overrides["write_dicom"] = True
    if fold_sweep:
        overrides["sweep_target"] = "fold"
    r = make_phantom(out, seed=seed, preset=preset, overwrite=overwrite, **overrides)
    typer.echo(f"phantom '{r.settings.preset}' seed {seed}: {r.out_dir} "
               f"({r.size_bytes / 1e6:.1f} MB, {r.n_frames} frames, {r.time_s:.1f} s)")

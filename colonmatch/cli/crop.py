"""`colonmatch crop RECON_DIR --out DIR`: the OC view around the polyp (colonmatch.recon.crop)."""

from __future__ import annotations

from pathlib import Path

import typer

from colonmatch.cli.app import app
from colonmatch.cli.options import overwrite_option


@app.command("crop")
def crop_command(
    recon_dir: Path = typer.Argument(..., help="Reconstruction folder (cloud.ply, poses.txt) "
                                               "written by `colonmatch reconstruct`."),
    out: Path = typer.Option(..., "--out", help="Crop folder to write (cloud.ply, crop.json)."),
    radius: float | None = typer.Option(None, "--radius", help="Crop radius, in the cloud's units."),
    ctc: Path | None = typer.Option(None, "--ctc",
                                    help="CTC folder: crop to its patch radius (mm; for a cloud "
                                         "from given, metric poses)."),
    overwrite: bool = overwrite_option("--out"),
) -> None:
    """Crop the fused cloud to the view around the fixated polyp: a geodesic disc of --radius,
    of the CTC patch radius with --ctc, else of 0.6 x the median camera distance."""
    from colonmatch.errors import InputError
    from colonmatch.recon.crop import crop_to_dir

    if radius is not None and ctc is not None:
        raise InputError("--radius/--ctc", "give one radius: --radius R or --ctc CTC_DIR, not both")
    if ctc is not None:
        from colonmatch.ctc import load_patches

        radius = load_patches(ctc).radius_mm
    res = crop_to_dir(recon_dir, out, radius=radius, overwrite=overwrite)
    how = (f"{res.settings.radius_ratio:g} x camera distance" if res.radius_rule == "ratio"
           else "CTC patch radius" if ctc is not None else "--radius")
    typer.echo(f"{res.n_points} points within {res.radius:.3g} ({how}) of the fixated point, "
               f"camera distance {res.camera_distance:.3g}")
    typer.echo(f"wrote {out}/cloud.ply, crop.json")

"""`colonmatch ctc CT --out DIR`: the CT colonography stage (colonmatch.ctc.extract_ctc)."""

from __future__ import annotations

from pathlib import Path

import typer

from colonmatch.cli import app


@app.command("ctc")
def ctc(
    ct: Path = typer.Argument(..., help="DICOM series folder or .nii/.nii.gz/.mha/.mhd/.nrrd file."),
    out: Path = typer.Option(..., "--out", help="CTC folder to write (colon.ply, patches.npz/.csv, ...)."),
    patches: int = typer.Option(370, "--patches", help="Number of surface patches (paper: 370)."),
    patch_radius: float | None = typer.Option(None, "--patch-radius", help="Geodesic patch radius, mm."),
    annotations: Path | None = typer.Option(None, "--annotations",
                                            help="Polyps: CSV polyp_id,x,y,z,diameter_mm or a truth.json."),
    seed_point: tuple[float, float, float] | None = typer.Option(
        None, "--seed-point", help="X Y Z (CT physical mm) inside the colon's air."),
    air_threshold: float | None = typer.Option(None, "--air-threshold", help="Air threshold, HU."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output folder."),
) -> None:
    """Segment the colon, mesh its wall and cut labelled surface patches."""
    import dataclasses

    from colonmatch.ctc import CTCSettings, extract_ctc

    changes = {"n_patches": patches}
    if patch_radius is not None:
        changes["patch_radius_mm"] = patch_radius
    if air_threshold is not None:
        changes["air_threshold_hu"] = air_threshold
    settings = dataclasses.replace(CTCSettings(), **changes)
    result = extract_ctc(ct, out, settings=settings, annotations=annotations,
                         seed_point_mm=None if seed_point is None else list(seed_point), overwrite=overwrite)
    ps = result.patches
    counts = ", ".join(f"{k} {int((ps.labels == k).sum())}" for k in ("polyp", "fold", "wall"))
    typer.echo(f"lumen {result.lumen_volume_ml:.1f} ml, wall {result.area_mm2 / 100:.0f} cm^2, "
               f"{result.n_triangles} triangles")
    typer.echo(f"{len(ps)} patches of radius {ps.radius_mm:g} mm ({counts}), "
               f"{int(ps.n_points.min())}-{int(ps.n_points.max())} points each")
    for p in result.polyps:
        typer.echo(f"polyp {p.polyp_id}: patch {p.patch_id}, centred on the annotation, "
                   f"wall {p.wall_distance_mm:.1f} mm from it")
    typer.echo("time " + ", ".join(f"{k} {v:.1f} s" for k, v in result.timings_s.items())
               + f" (total {sum(result.timings_s.values()):.1f} s) -> {result.out_dir}")

"""`colonmatch ctc CT --out DIR`: the CT colonography stage (colonmatch.ctc.extract_ctc)."""

from __future__ import annotations

from pathlib import Path

import typer

from colonmatch.cli.app import app
from colonmatch.cli.options import overwrite_option


@app.command("ctc")
def ctc(
    ct: Path = typer.Argument(..., help="DICOM series folder or .nii/.nii.gz/.mha/.mhd/.nrrd file."),
    out: Path | None = typer.Option(None, "--out",
                                    help="CTC folder to write (colon.ply, patches.npz/.csv, ...)."),
    patches: int = typer.Option(370, "--patches", help="Number of surface patches (paper: 370)."),
    patch_radius: float | None = typer.Option(None, "--patch-radius", help="Geodesic patch radius, mm."),
    annotations: Path | None = typer.Option(
        None, "--annotations",
        help="Polyps: CSV polyp_id,x,y,z,diameter_mm, a Slicer point list (.mrk.json) or a truth.json."),
    seed_point: tuple[float, float, float] | None = typer.Option(
        None, "--seed-point", help="X Y Z (CT physical mm) inside the colon's air."),
    air_threshold: float | None = typer.Option(None, "--air-threshold", help="Air threshold, HU."),
    series: str | None = typer.Option(
        None, "--series", help="The DICOM series, when the folder holds several: its SeriesInstanceUID, "
        "a unique prefix of it, its SeriesNumber (digits) or #K (the K-th of --list-series)."),
    list_series: bool = typer.Option(False, "--list-series",
                                     help="List the DICOM folder's series (no patient fields) and exit."),
    lumen_mask: Path | None = typer.Option(
        None, "--lumen-mask", help="Label image on the CT's grid (e.g. TotalSegmentator's colon): the "
        "colon instead of the built-in air segmentation; its one non-zero label, or --lumen-label's."),
    lumen_label: int | None = typer.Option(None, "--lumen-label",
                                           help="The colon's label in a multi-label --lumen-mask."),
    overwrite: bool = overwrite_option("--out"),
) -> None:
    """Segment the colon, mesh its wall and cut labelled surface patches."""
    import dataclasses

    from colonmatch.errors import InputError

    if list_series:
        from colonmatch.io.dicom import list_series as series_of

        found = series_of(ct)
        typer.echo(f"{len(found)} DICOM series in {ct.name}:")
        for k, s in enumerate(found, start=1):
            typer.echo("  " + s.describe(k))
        return
    if out is None:
        raise InputError("--out", "missing: the CTC folder to write")

    from colonmatch.ctc import CTCSettings, extract_ctc

    changes = {"n_patches": patches}
    if patch_radius is not None:
        changes["patch_radius_mm"] = patch_radius
    if air_threshold is not None:
        changes["air_threshold_hu"] = air_threshold
    settings = dataclasses.replace(CTCSettings(), **changes)
    result = extract_ctc(ct, out, settings=settings, annotations=annotations,
                         seed_point_mm=None if seed_point is None else list(seed_point), overwrite=overwrite,
                         series=series, lumen_mask=lumen_mask, lumen_label=lumen_label)
    ps = result.patches
    counts = ", ".join(f"{k} {int((ps.labels == k).sum())}" for k in ("polyp", "fold", "wall"))
    typer.echo(f"lumen {result.lumen_volume_ml:.1f} ml"
               + (f" (from {lumen_mask.name})" if lumen_mask is not None else "")
               + f", wall {result.area_mm2 / 100:.0f} cm^2, {result.n_triangles} triangles")
    typer.echo(f"{len(ps)} patches of radius {ps.radius_mm:g} mm ({counts}), "
               f"{int(ps.n_points.min())}-{int(ps.n_points.max())} points each")
    for p in result.polyps:
        typer.echo(f"polyp {p.polyp_id}: patch {p.patch_id}, centred on the annotation, "
                   f"wall {p.wall_distance_mm:.1f} mm from it")
    typer.echo("time " + ", ".join(f"{k} {v:.1f} s" for k, v in result.timings_s.items())
               + f" (total {sum(result.timings_s.values()):.1f} s) -> {result.out_dir}")

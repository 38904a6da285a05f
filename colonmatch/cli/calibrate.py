"""`colonmatch calibrate SOURCE --board 9x6 --square MM --out intrinsics.json`: camera intrinsics
from checkerboard views (colonmatch.calib); `--from-opencv FILE` converts an OpenCV YAML/XML."""

from __future__ import annotations

from pathlib import Path

import typer

from colonmatch.cli.app import app
from colonmatch.cli.options import overwrite_option


@app.command("calibrate")
def calibrate_command(
    source: Path | None = typer.Argument(None, help="Checkerboard images (a folder, natural "
                                                    "order) or a video."),
    out: Path = typer.Option(..., "--out", help="Intrinsics JSON to write."),
    board: str | None = typer.Option(None, "--board", help="Inner corners COLSxROWS, e.g. 9x6 "
                                                           "(a board of 10x7 squares)."),
    square: float | None = typer.Option(None, "--square", help="Square side, mm."),
    model: str = typer.Option("opencv", "--model", help="pinhole (no distortion), opencv "
                                                        "(k1 k2 p1 p2 k3) or fisheye (k1..k4)."),
    step: int = typer.Option(1, "--step", help="Use every STEP-th frame."),
    max_views: int = typer.Option(40, "--max-views", help="At most this many views in the fit, "
                                                          "spread over those found."),
    from_opencv: Path | None = typer.Option(None, "--from-opencv",
                                            help="Convert this OpenCV calibration file "
                                                 "(.yaml/.yml/.xml) instead of calibrating."),
    overwrite: bool = overwrite_option("--out"),
) -> None:
    """Calibrate the camera from views of a checkerboard; write the intrinsics JSON with the
    fit's RMS reprojection error, standard deviations, views and board.

    A view set that cannot determine the camera is refused (exit 2):
    fewer than 5 distinct board poses (views whose corners lie within 0.5 %
    of the image diagonal of another's are one pose); board planes that differ
    by less than 20 degrees (tilt the board between views); corners on less
    than 20 % of a 10x10 grid over the image; a fit whose 95 % interval of fx,
    fy, cx or cy exceeds 5 % of the value. --overwrite replaces only an
    intrinsics JSON that calibrate wrote.
    """
    from colonmatch.errors import InputError

    if from_opencv is not None:
        if source is not None or board is not None or square is not None:
            raise InputError("--from-opencv", "converts a file: give no SOURCE, --board or "
                             "--square with it")
        from colonmatch.calib import convert_intrinsics

        k = convert_intrinsics(from_opencv, out, overwrite=overwrite)
        typer.echo(f"{k.model} {k.width}x{k.height}: fx {k.fx:.2f} fy {k.fy:.2f} "
                   f"cx {k.cx:.2f} cy {k.cy:.2f} dist {_dist(k.dist)}")
        typer.echo(f"wrote {out}")
        return
    if source is None:
        raise InputError("SOURCE", "give the checkerboard images or video (or --from-opencv FILE)")
    for name, v in (("--board", board), ("--square", square)):
        if v is None:
            raise InputError(name, "is required: the board's inner corners (--board COLSxROWS) "
                             "and square side (--square MM)")
    from tqdm import tqdm

    from colonmatch.calib import calibrate_to_file

    # A progress bar on a terminal only (disable=None): a long video takes a while to search.
    with tqdm(desc="calibrate", unit="frame", disable=None, leave=False) as bar:
        seen = {"boards": 0}

        def on_frame(index: int, found: bool) -> None:
            seen["boards"] += found
            bar.set_postfix_str(f"board in {seen['boards']}", refresh=False)
            bar.update(1)

        res = calibrate_to_file(source, out, board=board, square_mm=square, model=model,
                                step=step, max_views=max_views, overwrite=overwrite,
                                on_frame=on_frame)
    k = res.intrinsics
    worst = max(range(res.n_views), key=lambda i: res.per_view_rms_px[i])
    typer.echo(f"board {board} found in {res.n_found} of {res.n_frames} frames; "
               f"{res.n_views} views in the fit")
    typer.echo(f"{k.model} {k.width}x{k.height}: fx {k.fx:.2f} fy {k.fy:.2f} cx {k.cx:.2f} "
               f"cy {k.cy:.2f} dist {_dist(k.dist)}")
    typer.echo(f"RMS reprojection error {res.rms_px:.3f} px (worst view: frame "
               f"{res.frames[worst]}, {res.per_view_rms_px[worst]:.3f} px)")
    if res.std_px is not None:
        typer.echo("standard deviations: " + " ".join(
            f"{name} {sd:.3g}" for name, sd in zip(("fx", "fy", "cx", "cy"), res.std_px,
                                                   strict=True)) + " px")
    typer.echo(f"wrote {out}")


def _dist(dist: tuple[float, ...]) -> str:
    return "[" + ", ".join(f"{v:.5g}" for v in dist) + "]"

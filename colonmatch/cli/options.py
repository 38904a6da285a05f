"""Options every heavy command shares, spelled once: ``--overwrite``, ``--workers``,
``--config``, and the pose and frame options of ``reconstruct`` and ``run``."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import typer


def overwrite_option(what: str = "OUT") -> bool:
    return typer.Option(False, "--overwrite",
                        help=f"Replace {what} if it is a colonmatch output (never an input).")


def workers_option(what: str) -> int | None:
    """``--workers N``; left out (None), the library takes the machine's cores."""
    return typer.Option(None, "--workers", metavar="N", show_default="the machine's cores",
                        help=f"Threads for {what}; the results are the same bytes whatever N.")


# --- A rerun from a record: --config --------------------------------------------------

def config_option(record: str, example: str) -> Path | None:
    """``--config FILE``: the settings of an earlier result, from its ``record``."""
    return typer.Option(None, "--config", metavar="FILE",
                        help=f"Run with exactly the settings an earlier result records in its "
                             f"{record} (e.g. {example}). Options that change a setting cannot "
                             "be given with it (an error, exit 2); those that change no result "
                             "can (--out, --overwrite, --workers, ...).")


def refuse_with_config(ctx: typer.Context, *, allowed: Iterable[str]) -> None:
    """With ``--config`` every setting comes from the record: an option given on the command
    line that is not in ``allowed`` (parameter names) is an :class:`InputError` naming it."""
    from colonmatch.errors import InputError

    # By name, not by class: typer may bring its own copy of click (typer._click), whose
    # Option and ParameterSource are not click's.
    keep = {"config", *allowed}
    for p in ctx.command.params:
        source = ctx.get_parameter_source(p.name)
        if (p.param_type_name == "option" and p.name not in keep and source is not None
                and source.name not in ("DEFAULT", "DEFAULT_MAP")):
            raise InputError(p.opts[0], "changes a setting, and --config gives every setting "
                             "(the recorded ones): give one or the other")


# --- Given poses: one set of options for `reconstruct` and `run` -------------------------

def pose_format_option() -> str:
    return typer.Option("auto", "--poses-format",
                        help="tum, colmap (a model folder or its images.txt/.bin), or auto.")


def pose_units_option() -> str:
    return typer.Option("mm", "--poses-units", help="Length unit of a TUM file: mm or m.")


def sensor_cam_option():
    return typer.Option(None, "--T-sensor-cam", metavar="FILE",
                        help="Hand-eye transform of an EM sensor: the camera's pose in the "
                             "sensor's frame, 4x4 (mm), so T_world_cam = T_world_sensor @ "
                             "T_sensor_cam (16 numbers, or JSON {\"T_sensor_cam\": ...}).")


def pose_offset_option() -> float:
    return typer.Option(0.0, "--poses-time-offset", metavar="S",
                        help="Tracker clock minus video clock, seconds.")


def pose_gap_option() -> float:
    return typer.Option(0.1, "--max-pose-gap", metavar="S",
                        help="Longest gap between two tracker samples a frame may be "
                             "interpolated in, seconds.")


def pose_source(poses, *, fmt: str, units: str, T_sensor_cam, offset_s: float, max_gap_s: float):
    """A :class:`colonmatch.io.poses.PoseSource` from the options (None: no file given)."""
    from colonmatch.errors import InputError
    from colonmatch.io.poses import PoseSource, read_T_sensor_cam

    if poses is None:
        if T_sensor_cam is not None:
            raise InputError("--T-sensor-cam", "needs --poses (the sensor's trajectory)")
        return None
    T = None if T_sensor_cam is None else read_T_sensor_cam(T_sensor_cam)
    try:
        return PoseSource(poses, format=fmt, units=units,
                          T_sensor_cam=None if T is None else tuple(map(tuple, T.tolist())),
                          time_offset_s=offset_s, max_gap_s=max_gap_s)
    except InputError as exc:       # PoseSource names its fields; the user typed options
        from colonmatch.run.settings import POSE_OPTIONS

        raise InputError(POSE_OPTIONS.get(exc.source, exc.source), exc.problem) from None


# --- Frames: the selection and scan of `reconstruct` and `run` ---------------------------

def scan_settings(scan: str, progressive: bool, full_size: bool, base) -> dict:
    """FrameSettings' upper_field and scale for --scan, --progressive and --full-size."""
    from colonmatch.errors import InputError

    scans = {"interlaced": True, "progressive": False, "auto": None}
    if scan not in scans:
        raise InputError("--scan", f"must be one of {', '.join(scans)}, got {scan!r}")
    if progressive:
        if scan == "auto":
            raise InputError("--progressive", "contradicts --scan auto")
        scan = "progressive"
    if scan == "interlaced" and not full_size:
        return {"upper_field": base.upper_field, "scale": base.scale}     # the paper's
    # None: half size for the scan found (auto); progressive half size = (0.5, 0.5).
    scale = (1.0, 1.0) if full_size else (None if scan == "auto" else (0.5, 0.5))
    return {"upper_field": scans[scan], "scale": scale}


def frame_bound(name: str, seconds: float | None, frame: int | None):
    """--start/--end (seconds, a float) or --start-frame/--end-frame (an index, an int)."""
    from colonmatch.errors import InputError

    if seconds is not None and frame is not None:
        raise InputError(f"--{name}", f"give --{name} (seconds) or --{name}-frame (index), "
                         "not both")
    return float(seconds) if seconds is not None else frame

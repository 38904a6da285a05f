"""`run_case`: CTC patches → OC reconstruction → crop to the view → scoring → report.

Reads like the pipeline it runs: one stage per step, each through its own entry function and
its own writer, the resolved settings and per-stage timings saved next to the results
(``run.json``). ``colonmatch ctc``, ``reconstruct``, ``crop`` and ``score`` run the same
stages one by one and give the same ``scores.csv``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from colonmatch.io.atomic import atomic_dir
from colonmatch.registration.settings import resolve_score_settings
from colonmatch.run.case import find_case
from colonmatch.run.settings import POSE_MODES, RunSettings, is_metric

REVIEW_FILE = "review.json"           # the viewer's (viewer.review); kept by --overwrite


@dataclasses.dataclass(frozen=True)
class RunResult:
    out_dir: Path
    timings_s: dict
    summary: dict                       # method → MethodSummary
    figures: tuple                      # PaperFigures per method
    report_md: Path


def run_case(case_dir: str | Path, out_dir: str | Path, *, settings: RunSettings = RunSettings(),
             overwrite: bool = False, record_paths: bool = False, echo=print) -> RunResult:
    """The whole pipeline on one case folder; writes ``out_dir`` atomically.

    ``out_dir`` gets ``ctc/``, ``recon/``, ``crop/``, ``score/``, ``report.md``,
    ``report.html``, ``figures/``, ``paper_figures.json`` and ``run.json``.

    Args:
        record_paths: name the inputs by absolute paths in run.json, reconstruction.json and
            the report; by default they are named as :mod:`colonmatch.io.paths` says (relative
            to the result, or by name), since input paths often hold a patient's name.
    """
    import numpy as np

    from colonmatch.ctc import extract_ctc
    from colonmatch.ctc.annotations import read_annotations
    from colonmatch.io.paths import recorded_path
    from colonmatch.recon import reconstruct
    from colonmatch.recon.crop import crop_to_dir
    from colonmatch.registration.methods import get_method
    from colonmatch.run.record import RunInputs, RunRecord, write_paper_figures, write_run_record
    from colonmatch.run.report import case_preset, write_report
    from colonmatch.scoring import paper_figures, score_to_dir, summarise_table, target_polyp

    case = find_case(case_dir, poses=_pose_path(settings.poses, case_dir), series=settings.series)
    for m in settings.methods:       # unknown names fail before any work
        get_method(m)
    pose_source = None if case.poses is None else settings.pose_source(case.poses)
    if pose_source is None:
        _check_no_pose_options(settings)
    else:                            # read now: a bad pose file fails before the CT's work
        from colonmatch.io.poses import check_pose_file

        check_pose_file(pose_source)
    out_dir = Path(out_dir)
    timings: dict[str, float] = {}
    # The files run reads, not the case folder: a result may go inside it (case/result).
    inputs = (case.ct, case.frames, case.intrinsics, case.poses, case.annotations, case.truth,
              case.lumen_mask, case.frame_mask)
    with atomic_dir(out_dir, overwrite=overwrite, inputs=inputs, command="run") as tmp:
        # 1. CT colonography: lumen, wall mesh and labelled patches.
        echo(f"[1/5] CTC patches from {case.ct.name}")
        t = time.perf_counter()
        ctc = extract_ctc(case.ct, tmp / "ctc", settings=settings.ctc, annotations=case.annotations,
                          series=case.series, lumen_mask=case.lumen_mask)
        timings["ctc"] = time.perf_counter() - t
        echo(f"      {len(ctc.patches)} patches, lumen {ctc.lumen_volume_ml:.0f} ml, {timings['ctc']:.1f} s")
        # 2. OC reconstruction: plane sweep over the video, fused into one cloud.
        pose_note = case.poses.name if case.poses else "tracked from the frames"
        echo(f"[2/5] OC reconstruction of {case.frames.name} (poses: {pose_note})")
        t = time.perf_counter()
        recon = reconstruct(case.frames, case.intrinsics, tmp / "recon", poses=pose_source,
                            mask=case.frame_mask, settings=settings.recon,
                            record_paths=record_paths)
        # Given poses are in mm (an EM tracker, ground truth) unless they are COLMAP's.
        metric = is_metric(settings, poses_given=recon.metric)
        timings["reconstruct"] = time.perf_counter() - t
        echo(f"      {len(recon.cloud.points)} points, {timings['reconstruct']:.1f} s")
        # 3. The OC view around the polyp: the region the sweep fixates, as wide as a CTC
        #    patch when the cloud is in mm.
        t = time.perf_counter()
        #    Cropped from the files `reconstruct` wrote, as `colonmatch crop` does.
        view = crop_to_dir(tmp / "recon", tmp / "crop", settings=settings.crop,
                           radius=ctc.patches.radius_mm if metric else None)
        timings["crop"] = time.perf_counter() - t
        echo(f"[3/5] OC view around the fixated point: {view.n_points} points within "
             f"{view.radius:.3g}")
        # 4. Scoring: every method against every patch.
        echo(f"[4/5] scoring {len(ctc.patches)} patches with {', '.join(settings.methods)} "
             f"({'scale fixed: metric poses' if metric else 'scale estimated: tracked poses'})")
        t = time.perf_counter()
        table = score_to_dir(tmp / "crop" / "cloud.ply", tmp / "ctc", tmp / "score",
                             methods=settings.methods, cameras=tmp / "recon" / "poses.txt",
                             settings=resolve_score_settings(settings.score, metric=metric))
        timings["score"] = time.perf_counter() - t
        for m in table.methods:
            timings[f"score:{m.name}"] = m.time_s
        # 5. Report: the paper's Table 1 and Fig. 5-6, timings, how to open the viewer.
        echo("[5/5] report")
        t = time.perf_counter()
        figures = paper_figures(table, target_polyp(case.truth))
        write_paper_figures(tmp, figures)
        diameters = ({p.polyp_id: p.diameter_mm for p in read_annotations(case.annotations).polyps}
                     if case.annotations else {})
        # The case as this folder names it, its inputs as the case folder does (run.json's
        # format); the final folder, not tmp, is what the paths are relative to.
        case_name = recorded_path(case.root, out_dir, absolute=record_paths)
        named = RunInputs(**{k: None if getattr(case, k) is None
                             else recorded_path(getattr(case, k), case.root, absolute=record_paths)
                             for k in RunInputs.names()})
        timings["report"] = 0.0          # the report's own table lists it; measured below
        report = write_report(tmp, table=table, figures=figures,
                              cloud_world=np.asarray(recon.cloud.points),
                              T_world_cam=recon.T_world_cam, timings=timings,
                              view_dir=recorded_path(out_dir, out_dir, absolute=record_paths),
                              case_name=case_name, diameters=diameters,
                              preset=case_preset(case.truth))
        timings["report"] = time.perf_counter() - t
        resolved = settings
        if settings.poses not in POSE_MODES:        # a TUM file: named as inputs.poses is
            resolved = dataclasses.replace(settings, poses=named.poses)
        write_run_record(tmp, RunRecord(case=case_name, inputs=named, metric=metric,
                                        settings=resolved, timings_s=timings))
        # A reviewer's verdicts are the user's work, not ours to drop with --overwrite: they
        # come along (the viewer marks a review of an answer that has since changed).
        if overwrite and (out_dir / REVIEW_FILE).is_file():
            import shutil

            shutil.copy2(out_dir / REVIEW_FILE, tmp / REVIEW_FILE)
    return RunResult(out_dir, timings, summarise_table(table), figures, out_dir / report.name)


def _check_no_pose_options(settings: RunSettings) -> None:
    """Tracked poses (no trajectory): an option that says how to read one would be ignored,
    and the run would not be the one asked for."""
    from colonmatch.errors import InputError
    from colonmatch.run.settings import POSE_OPTIONS

    unused = {"T_sensor_cam": settings.T_sensor_cam is not None,
              "units": settings.poses_units != "mm",
              "time_offset_s": settings.poses_time_offset_s != 0}
    for name, given in unused.items():
        if given:
            raise InputError(POSE_OPTIONS[name], f"applies to a trajectory, and this run tracks "
                             f"the camera (--poses {settings.poses}, no trajectory file): give "
                             "--poses FILE, or leave the option out")


def _pose_path(poses: str, case_dir: str | Path) -> str:
    """``RunSettings.poses`` as ``find_case`` takes it: a relative pose file not found from
    the working folder but inside the case folder is the case's (as run.json names it)."""
    if poses in POSE_MODES or Path(poses).is_absolute() or Path(poses).exists():
        return poses
    inside = Path(case_dir) / poses
    return str(inside) if inside.exists() else poses

"""`run_case`: frames → reconstruction → CTC patches → scoring with every method → report.

Reads like the pipeline it runs: one stage per step, each through its own entry function, the
resolved settings and per-stage timings saved next to the results (``run.json``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from colonmatch.ctc import CTCSettings
from colonmatch.io.atomic import atomic_dir
from colonmatch.recon import ReconSettings, SweepSettings
from colonmatch.recon.roi import ROISettings
from colonmatch.registration.settings import ScoreSettings, resolve_score_settings
from colonmatch.run.case import find_case

RUN_METHODS = ("matcher", "cpd", "icp-point", "icp-plane", "gicp")


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """Settings of the whole run; each stage keeps its own dataclass."""

    poses: str = "auto"                 # auto | track | gt | path to a TUM file
    methods: tuple[str, ...] = RUN_METHODS
    ctc: CTCSettings = CTCSettings()
    # ZNCC, not the paper's variance cost: the scope's light moves with it, so brightness
    # changes between views (paper phantom: 0.26 vs 0.95 mm median error, issue 4's note).
    recon: ReconSettings = ReconSettings(sweep=SweepSettings(cost="zncc"))
    roi: ROISettings = ROISettings()
    score: ScoreSettings = ScoreSettings()
    # Given poses (EM tracker, SLAM with scale, ground truth) are in mm: then the registration
    # keeps scale 1, which separates patches far better than a free scale. Tracked poses from
    # monocular video have a free scale, so it is estimated. "auto" decides by the poses.
    metric_scale: str = "auto"          # auto | yes | no


@dataclasses.dataclass(frozen=True)
class RunResult:
    out_dir: Path
    timings_s: dict
    summary: dict                       # score summary per method
    report_md: Path


def run_case(case_dir: str | Path, out_dir: str | Path, *, settings: RunSettings = RunSettings(),
             overwrite: bool = False, echo=print, display_dir: str | Path | None = None,
             display_case: str | Path | None = None) -> RunResult:
    """The whole pipeline on one case folder; writes ``out_dir`` atomically.

    ``out_dir`` gets ``ctc/``, ``recon/``, ``score/``, ``report.md``, ``report.html``,
    ``figures/`` and ``run.json``. ``display_dir`` / ``display_case`` are the names the
    report shows, when the caller writes through a temporary folder of its own.
    """
    from colonmatch.ctc import extract_ctc
    from colonmatch.recon import reconstruct
    from colonmatch.run.report import write_report
    from colonmatch.scoring import score_to_dir

    case = find_case(case_dir, poses=settings.poses)
    from colonmatch.registration.methods import get_method

    for m in settings.methods:       # unknown names fail before any work
        get_method(m)
    timings: dict[str, float] = {}
    with atomic_dir(out_dir, overwrite=overwrite) as tmp:
        # 1. CT colonography: lumen, wall mesh and labelled patches.
        echo(f"[1/4] CTC patches from {case.ct.name}")
        t = time.perf_counter()
        ctc = extract_ctc(case.ct, tmp / "ctc", settings=settings.ctc, annotations=case.annotations)
        timings["ctc"] = time.perf_counter() - t
        echo(f"      {len(ctc.patches)} patches, lumen {ctc.lumen_volume_ml:.0f} ml, {timings['ctc']:.1f} s")
        # 2. OC reconstruction: plane sweep over the video, fused into one cloud.
        pose_note = case.poses.name if case.poses else "tracked from the frames"
        echo(f"[2/4] OC reconstruction of {case.frames.name} (poses: {pose_note})")
        t = time.perf_counter()
        recon = reconstruct(case.frames, case.intrinsics, tmp / "recon", poses=case.poses,
                            settings=settings.recon)
        timings["reconstruct"] = time.perf_counter() - t
        echo(f"      {len(recon.cloud.points)} points, {timings['reconstruct']:.1f} s")
        # 2b. The OC view around the polyp: the region the sweep fixates, thinned.
        import open3d as o3d

        from colonmatch.recon.roi import crop_to_roi

        metric = settings.metric_scale == "yes" or (settings.metric_scale == "auto" and not recon.tracked)
        roi_cloud, roi = crop_to_roi(recon.cloud, recon.T_world_cam, settings=settings.roi,
                                     radius=ctc.patches.radius_mm if metric else None)
        o3d.io.write_point_cloud(str(tmp / "recon" / "cloud_roi.ply"), roi_cloud)
        (tmp / "recon" / "roi.json").write_text(json.dumps(
            {"fixation_world": roi.fixation_world.tolist(), "radius": roi.radius,
             "camera_distance": roi.camera_distance, "n_points": roi.n_points}, indent=2) + "\n")
        echo(f"      OC view around the fixated point: {roi.n_points} points within {roi.radius:.3g}")
        # 3. Scoring: every method against every patch.
        score_settings = resolve_score_settings(settings.score, metric=metric)
        echo(f"[3/4] scoring {len(ctc.patches)} patches with {', '.join(settings.methods)} "
             f"({'scale fixed: metric poses' if metric else 'scale estimated: tracked poses'})")
        t = time.perf_counter()
        table = score_to_dir(tmp / "recon" / "cloud_roi.ply", tmp / "ctc", tmp / "score",
                             methods=settings.methods, settings=score_settings)
        timings["score"] = time.perf_counter() - t
        for m in table.methods:
            timings[f"score:{m.method}"] = m.time_s
        summary = table.summary()
        # 4. Report: the paper's Table 1 and Fig. 5-6, timings, how to open the viewer.
        echo("[4/4] report")
        t = time.perf_counter()
        timings["report"] = 0.0          # the report's own table lists it; measured below
        report = write_report(tmp, table=table, ctc=ctc, recon=recon, case=case, timings=timings,
                              final_dir=Path(display_dir or out_dir),
                              case_name=str(display_case or case.root))
        timings["report"] = time.perf_counter() - t
        resolved = {"case": str(Path(case_dir).resolve()), "inputs": {
            k: (str(v) if v is not None else None) for k, v in dataclasses.asdict(case).items()},
            "settings": json.loads(json.dumps(dataclasses.asdict(settings), default=str)),
            "timings_s": timings}
        (tmp / "run.json").write_text(json.dumps(resolved, indent=2) + "\n")
    return RunResult(Path(out_dir), timings, summary, Path(out_dir) / report.name)

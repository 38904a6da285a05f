"""`run_batch`: many cases × settings through `run_case` on Dask, collected into one table.

Each case's result folder is written atomically by `run_case`, so a folder with ``run.json``
is finished: after a crash the batch skips it and loses nothing. ``rescore`` names methods to
score again in finished folders (after a change to them: `colonmatch.run.rescore`). The table is rebuilt from
the finished folders at the end of every batch (CSV, one row per case, pose mode and method).
"""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Sequence
from pathlib import Path

from colonmatch.errors import InputError
from colonmatch.run.pipeline import RUN_METHODS, RunSettings

TABLE_FIELDS = ("case", "poses", "method", "best_patch", "best_label", "correct_polyp", "correct_patch",
                "correct_rank", "top1", "top5", "top1_reported", "sigma_correct_mm",
                "ratio_nearest_wrong_polyp", "time_s", "status")


@dataclasses.dataclass(frozen=True)
class BatchJob:
    case: Path
    poses: str
    out: Path


@dataclasses.dataclass(frozen=True)
class BatchResult:
    table: Path
    n_done: int
    n_skipped: int
    n_failed: int


def _run_one(job: BatchJob, methods: tuple[str, ...]) -> dict:
    """One case on a worker; failures come back as a status line, not an exception."""
    import traceback

    from colonmatch.run.pipeline import run_case

    try:
        from colonmatch.registration.settings import ScoreSettings

        # One batch progress bar, not one per patch loop of every worker.
        settings = RunSettings(poses=job.poses, methods=methods, score=ScoreSettings(progress=False))
        run_case(job.case, job.out, settings=settings, echo=lambda *_: None)
        return {"case": str(job.case), "poses": job.poses, "status": "ok"}
    except InputError as exc:
        return {"case": str(job.case), "poses": job.poses, "status": f"input error: {exc}"}
    except Exception as exc:  # a crash in one case must not stop the batch
        tb = traceback.format_exc(limit=-3).replace("\n", " | ")   # where it failed
        return {"case": str(job.case), "poses": job.poses, "status": f"failed: {exc!r} {tb}"}


def _rescore_one(job: BatchJob, methods: tuple[str, ...]) -> dict:
    """Rescore ``methods`` in one finished folder on a worker; failures come back as status."""
    from colonmatch.registration.settings import ScoreSettings
    from colonmatch.run.rescore import rescore_result

    try:
        rescore_result(job.out, methods, settings=RunSettings(score=ScoreSettings(progress=False)))
        return {"case": str(job.case), "poses": job.poses, "status": "ok"}
    except Exception as exc:  # one bad folder must not stop the batch
        return {"case": str(job.case), "poses": job.poses, "status": f"rescore failed: {exc!r}"}


def rows_of(result_dir: Path, case: str, poses: str) -> list[dict]:
    """Table rows of one finished result folder (one per method)."""
    from colonmatch.scoring import load_paper_figures, load_run_record, load_summary, target_polyp

    summary = load_summary(result_dir / "score")
    truth_polyp = target_polyp(load_run_record(result_dir).truth)
    out = []
    for f in load_paper_figures(result_dir):
        s = summary[f.method]
        which = s.which_polyp
        out.append({
            "case": case, "poses": poses, "method": f.method, "best_patch": f.best_patch,
            "best_label": f.best_label, "correct_polyp": truth_polyp,
            "correct_patch": f.correct_patch, "correct_rank": f.correct_rank,
            "top1": int(f.correct_rank == 1),
            "top5": int(f.correct_rank is not None and f.correct_rank <= 5),
            "top1_reported": (int(which is not None and which.polyp_id == truth_polyp)
                              if truth_polyp is not None else ""),
            "sigma_correct_mm": f.sigma_correct_mm, "ratio_nearest_wrong_polyp": f.ratio_other_polyp,
            "time_s": round(s.time_s, 2), "status": "ok",
        })
    return out


def run_batch(cases: Sequence[str | Path], out_dir: str | Path, *, poses: Sequence[str] = ("gt",),
              methods: Sequence[str] = RUN_METHODS, scheduler: str | None = None, workers: int = 1,
              progress: bool = True, rescore: Sequence[str] = ()) -> BatchResult:
    """Run every case with every pose mode; resumable; returns where the table is.

    Args:
        cases: case folders (what `colonmatch phantom` writes).
        poses: pose modes for `run_case` (``gt``, ``track``, ``auto``).
        scheduler: address of an existing Dask scheduler; None starts a LocalCluster with
            ``workers`` single-threaded processes.
        rescore: methods to score again in the folders already finished (those whose
            recorded settings for the method are not the current ones).
    """
    from dask.distributed import Client, LocalCluster, as_completed
    from tqdm import tqdm

    out_dir = Path(out_dir)
    cases = [Path(c) for c in cases]
    for c in cases:
        if not c.is_dir():
            raise InputError(c, "case folder not found")
    names = [c.name for c in cases]
    if len(set(names)) != len(names):
        raise InputError("cases", "two case folders share a name; results would collide")
    (out_dir / "cases").mkdir(parents=True, exist_ok=True)
    jobs, redo, skipped = [], [], 0
    for c in cases:
        for p in poses:
            res = out_dir / "cases" / f"{c.name}__{p}"
            if (res / "run.json").is_file():
                skipped += 1
                if rescore:
                    redo.append(BatchJob(c.resolve(), p, res))
                continue
            jobs.append(BatchJob(c.resolve(), p, res))
    failed: list[dict] = []
    if jobs or redo:
        if scheduler:
            client = Client(scheduler)
            cluster = None
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, host="127.0.0.1")
            client = Client(cluster)
        try:
            futures = [client.submit(_rescore_one, j, tuple(rescore), pure=False) for j in redo]
            futures += [client.submit(_run_one, j, tuple(methods), pure=False) for j in jobs]
            for fut in tqdm(as_completed(futures), total=len(futures), desc="batch", disable=not progress):
                r = fut.result()
                if r["status"] != "ok":
                    failed.append(r)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    table = _write_table(out_dir, cases, poses, failed)
    return BatchResult(table, len(jobs) - len(failed), skipped, len(failed))


def _write_table(out_dir: Path, cases, poses, failed: list[dict]) -> Path:
    from colonmatch.io.atomic import atomic_path

    rows = []
    for c in cases:
        for p in poses:
            res = out_dir / "cases" / f"{c.name}__{p}"
            if (res / "run.json").is_file():
                rows += rows_of(res, c.name, p)
    for f in failed:
        rows.append({"case": Path(f["case"]).name, "poses": f["poses"], "status": f["status"]})
    path = out_dir / "results.csv"
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=TABLE_FIELDS, restval="")
        w.writeheader()
        w.writerows(rows)
    return path

"""`run_batch`: many cases × settings through `run_case` on Dask, collected into one table.

Each case's result folder is written atomically by `run_case`, so a folder with ``run.json``
is finished: after a crash the batch skips it and loses nothing. ``rescore`` names methods to
score again in finished folders (after a change to them: `colonmatch.run.rescore`). The table is rebuilt from
the finished folders at the end of every batch (CSV, one row per case, pose mode and method).

Paths in what a batch writes follow :mod:`colonmatch.io.paths`: ``results.csv`` names cases
by folder name, and a failed case's one-line reason there, with its traceback in
``batch.log`` beside it, names paths relative to the batch folder (absolute ones only with
``record_paths``).

On a cluster (``scheduler``) the workers read the cases and write the results, so both must
be on a file system every worker sees, under the same paths: jobs carry resolved paths, since
a worker's working folder is not the client's. A worker lost mid-case (killed, out of memory,
its node gone) loses nothing: the scheduler runs the case again on another worker (up to
``distributed.scheduler.allowed-failures`` times, then the case fails and the batch goes on),
and the lost attempt's temporary folder is removed when the batch ends.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
from collections.abc import Iterator, Sequence
from pathlib import Path

from colonmatch.errors import InputError
from colonmatch.run.record import RUN_FILE
from colonmatch.run.settings import POSE_MODES, RUN_METHODS, RunSettings

TABLE_FIELDS = ("case", "poses", "method", "best_patch", "best_label", "correct_polyp", "correct_patch",
                "correct_rank", "top1", "top5", "top1_reported", "sigma_correct_mm",
                "ratio_nearest_wrong_polyp", "answer_polyp", "log_ratio", "confidence", "time_s",
                "status")


@dataclasses.dataclass(frozen=True)
class BatchJob:
    case: Path
    poses: str
    out: Path


@dataclasses.dataclass(frozen=True)
class CaseFailure:
    """A case (and pose mode) that failed: ``reason`` is one line, paths as results.csv
    names them; the traceback is in batch.log."""

    case: str
    poses: str
    reason: str


@dataclasses.dataclass(frozen=True)
class BatchResult:
    table: Path
    n_done: int
    n_skipped: int
    n_failed: int
    failures: tuple[CaseFailure, ...] = ()

    @property
    def log(self) -> Path:
        return self.table.with_name(LOG_FILE)


LOG_FILE = "batch.log"
CONNECT_TIMEOUT_S = 30      # for the scheduler to answer before the batch gives up on it


def _outcome(job: BatchJob, reason: str | None, tb: str = "") -> dict:
    return {"case": str(job.case), "poses": job.poses, "reason": reason, "traceback": tb}


def _failure(job: BatchJob, exc: Exception, what: str) -> dict:
    """A one-line reason for results.csv, the traceback for batch.log."""
    import traceback

    line = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
    return _outcome(job, f"{what}: {' '.join(line.split())}", traceback.format_exc())


def _run_one(job: BatchJob, settings: RunSettings, record_paths: bool = False) -> dict:
    """One case on a worker; failures come back as an outcome, not an exception."""
    from colonmatch.run.pipeline import run_case

    if (job.out / RUN_FILE).is_file():
        # Finished by an earlier attempt whose worker was lost before it could report.
        return _outcome(job, None)
    try:
        run_case(job.case, job.out, settings=settings, record_paths=record_paths,
                 echo=lambda *_: None)
        return _outcome(job, None)
    except InputError as exc:
        return _failure(job, exc, "input error")
    except Exception as exc:  # a crash in one case must not stop the batch
        return _failure(job, exc, "failed")


def _rescore_one(job: BatchJob, methods: tuple[str, ...], settings: RunSettings) -> dict:
    """Rescore ``methods`` in one finished folder on a worker; failures come back as outcome."""
    from colonmatch.run.rescore import rescore_result

    try:
        rescore_result(job.out, methods, settings=settings, case_dir=job.case)
        return _outcome(job, None)
    except Exception as exc:  # one bad folder must not stop the batch
        return _failure(job, exc, "rescore failed")


def _check_names(methods: Sequence[str], rescore: Sequence[str], poses: Sequence[str]) -> None:
    """Unknown methods and pose modes are InputErrors before any case or cluster starts."""
    from colonmatch.registration.methods import get_method

    if not methods:
        raise InputError("--method", "no methods to score with")
    for option, names in (("--method", methods), ("--rescore", rescore)):
        for m in names:
            try:
                get_method(m)
            except InputError as exc:
                raise InputError(option, exc.problem) from None
    for p in poses:
        if p not in POSE_MODES:
            raise InputError("--poses", f"unknown pose mode {p!r}; valid: {', '.join(POSE_MODES)}")


def rows_of(result_dir: Path, case: str, poses: str, *,
            case_dir: str | Path | None = None) -> list[dict]:
    """Table rows of one finished result folder (one per method); ``case_dir``: where the
    case folder is, if not where run.json says (:meth:`RunRecord.path`)."""
    from colonmatch.run.folders import ResultFolder
    from colonmatch.run.record import load_paper_figures
    from colonmatch.scoring import load_summary, target_polyp

    folder = ResultFolder.open(result_dir)
    summary = load_summary(folder.score)
    truth_polyp = target_polyp(folder.input_path("truth", case_dir=case_dir))
    out = []
    for f in load_paper_figures(folder.root):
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
            "answer_polyp": "" if s.verdict.polyp_id is None else s.verdict.polyp_id,
            "log_ratio": s.verdict.log_ratio, "confidence": s.verdict.confidence,
            "time_s": round(s.time_s, 2), "status": "ok",
        })
    return out


def run_batch(cases: Sequence[str | Path], out_dir: str | Path, *, poses: Sequence[str] = ("track",),
              methods: Sequence[str] = RUN_METHODS, scheduler: str | None = None, processes: int = 1,
              progress: bool = True, rescore: Sequence[str] = (), record_paths: bool = False,
              settings: RunSettings = RunSettings()) -> BatchResult:
    """Run every case with every pose mode; resumable; returns where the table is.

    A case that fails does not stop the others: it is a :class:`CaseFailure` of the result,
    a row of the table and a traceback in batch.log. Bad arguments (an unknown method or pose
    mode, a missing case folder) are an InputError before any case or cluster starts.

    Args:
        cases: case folders (what `colonmatch phantom` writes).
        poses: pose modes for `run_case` (``gt``, ``track``, ``auto``).
        scheduler: address of a running Dask scheduler (``tcp://HOST:8786``), whose workers
            see the cases and ``out_dir`` under the same paths; None starts a LocalCluster
            with ``processes`` single-threaded processes. An unreachable one is an InputError.
        rescore: methods to score again in the folders already finished (those whose
            recorded settings for the method are not the current ones).
        record_paths: each run names its inputs by absolute paths (`run_case`), and so do
            the failures.
        settings: every case's settings but its pose mode and methods (``poses``,
            ``methods``); for rescoring, its score settings.
    """
    from colonmatch.io.atomic import resumable_dir

    _check_names(methods, rescore, poses)
    out_dir = Path(out_dir)
    cases = [Path(c) for c in cases]
    if not cases:
        raise InputError("cases", "no case folders given")
    for c in cases:
        if not c.is_dir():
            raise InputError(c, "case folder not found")
    seen: dict[str, Path] = {}
    for c in cases:
        other = seen.setdefault(c.name, c)
        if other is c:
            continue
        if other.resolve() == c.resolve():
            raise InputError(c, "case folder given twice")
        raise InputError(c, f"shares its name with the case folder {other}: their results "
                         "would collide (cases/NAME__POSES); rename one")
    (resumable_dir(out_dir, inputs=cases, command="batch") / "cases").mkdir(exist_ok=True)
    jobs, redo, skipped = [], [], 0
    for c in cases:
        for p in poses:
            res = out_dir / "cases" / f"{c.name}__{p}"
            if (res / RUN_FILE).is_file():
                skipped += 1
                if rescore:
                    redo.append(BatchJob(c.resolve(), p, res.resolve()))
                continue
            jobs.append(BatchJob(c.resolve(), p, res.resolve()))
    failed: list[dict] = []
    n_run_failed = 0
    if jobs or redo:
        from dask.distributed import as_completed
        from tqdm import tqdm

        # One batch progress bar, not one per patch loop of every worker.
        score = dataclasses.replace(settings.score, progress=False)
        with _client(scheduler, processes) as client:
            futures = {client.submit(_rescore_one, j, tuple(rescore),
                                     dataclasses.replace(settings, score=score), pure=False): j
                       for j in redo}
            runs = {client.submit(_run_one, j, dataclasses.replace(
                        settings, poses=j.poses, methods=tuple(methods), score=score),
                        record_paths, pure=False): j for j in jobs}
            futures.update(runs)
            for fut in tqdm(as_completed(futures), total=len(futures), desc="batch", disable=not progress):
                try:
                    r = fut.result()
                except Exception as exc:     # KilledWorker: the case took down every worker it met
                    r = _failure(futures[fut], exc, "failed on the cluster")
                if r["reason"] is not None:
                    failed.append(_redacted(r, out_dir, record_paths))
                    n_run_failed += fut in runs
        _remove_lost_attempts(jobs)
    table = _write_table(out_dir, cases, poses, failed)
    failures = tuple(CaseFailure(Path(f["case"]).name, f["poses"], f["reason"]) for f in failed)
    _write_log(out_dir / LOG_FILE, failed)
    return BatchResult(table, len(jobs) - n_run_failed, skipped, len(failures), failures)


@contextlib.contextmanager
def _client(scheduler: str | None, processes: int) -> Iterator:
    """A Dask client of the scheduler at ``scheduler``, or of a LocalCluster it owns and closes.

    The scheduler's cluster is not ours: closing the client leaves it and its workers running.
    """
    from dask.distributed import Client, LocalCluster

    if not scheduler:
        with LocalCluster(n_workers=processes, threads_per_worker=1, processes=True,
                          dashboard_address=None, host="127.0.0.1") as cluster, \
                Client(cluster) as client:
            yield client
        return
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, ValueError, TypeError) as exc:
        raise InputError("--scheduler", f"no Dask scheduler at {scheduler!r}: "
                         f"{' '.join(str(exc).split())}; start one with `dask scheduler`, or "
                         "leave --scheduler out to run on this machine") from exc
    with client:
        yield client


def _remove_lost_attempts(jobs: Sequence[BatchJob]) -> None:
    """Remove the temporary folders of attempts whose worker died (`atomic_dir` could not).

    Called once every job has come back, so no attempt of this batch is still writing one.
    """
    import shutil

    from colonmatch.io.atomic import temp_glob

    for j in jobs:
        for tmp in j.out.parent.glob(temp_glob(j.out)):
            shutil.rmtree(tmp, ignore_errors=True)


def _redacted(outcome: dict, out_dir: Path, record_paths: bool) -> dict:
    """The outcome with its case's and the batch folder's paths named as the batch folder
    names them (:mod:`colonmatch.io.paths`): messages and tracebacks hold absolute ones."""
    import re

    from colonmatch.io.paths import recorded_path

    swaps = {str(Path(p).resolve()): recorded_path(p, out_dir, absolute=record_paths)
             for p in (outcome["case"], out_dir)}

    def redact(text: str) -> str:
        for absolute in sorted(swaps, key=len, reverse=True):     # the case may lie inside
            # Whole path components only: /data/b is not the start of /data/bx.
            text = re.sub(re.escape(absolute) + r"(?=$|[/\\\s'\":,;)\]])",
                          lambda _, name=swaps[absolute]: name, text)
        return text

    return {**outcome, "reason": redact(outcome["reason"]),
            "traceback": redact(outcome["traceback"])}


def _write_log(path: Path, failed: list[dict]) -> None:
    """batch.log: each failure of this batch with its traceback (written every batch)."""
    from colonmatch.io.atomic import atomic_path

    text = "".join(f"{Path(f['case']).name} (poses {f['poses']}): {f['reason']}\n"
                   f"{f['traceback'].rstrip()}\n\n" for f in failed) or "no case failed\n"
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _write_table(out_dir: Path, cases, poses, failed: list[dict]) -> Path:
    from colonmatch.io.atomic import atomic_path

    rows = []
    for c in cases:
        for p in poses:
            res = out_dir / "cases" / f"{c.name}__{p}"
            if (res / RUN_FILE).is_file():
                rows += rows_of(res, c.name, p, case_dir=c)
    for f in failed:
        rows.append({"case": Path(f["case"]).name, "poses": f["poses"], "status": f["reason"]})
    path = out_dir / "results.csv"
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=TABLE_FIELDS, restval="")
        w.writeheader()
        w.writerows(rows)
    return path

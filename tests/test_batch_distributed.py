"""`colonmatch batch --scheduler` on a real Dask cluster: a `dask scheduler` and two
`dask worker` processes on 127.0.0.1.

Slow: three small phantoms through the cluster give the bytes a local run gives; a worker
killed mid-case loses nothing (the scheduler runs its cases again on the other worker) and
leaves no half-written folder. Fast: an unreachable scheduler is a one-line error, and a
case whose task dies on the cluster is a failed row, not the end of the batch.
"""

from __future__ import annotations

import csv
import functools
import os
import sys
import threading
import time
from pathlib import Path

import pytest

from colonmatch.errors import InputError
from tests.fixtures.local_cluster import Cluster

CASES = ("c0", "c1", "c2")


def _small_settings():
    """20 patches, not the paper's 370: scoring is most of a case's time."""
    from colonmatch.ctc import CTCSettings
    from colonmatch.run import RunSettings

    return RunSettings(ctc=CTCSettings(n_patches=20))


def _main(monkeypatch, *args: str) -> int:
    from colonmatch.cli import main

    monkeypatch.setattr(sys, "argv", ["colonmatch", *args])
    with pytest.raises(SystemExit) as exc:
        main()
    return exc.value.code


# ----- fast: the client's side of a cluster -----

def test_unreachable_scheduler_is_an_input_error(tmp_path, monkeypatch, capsys):
    import colonmatch.run.batch as batch

    monkeypatch.setattr(batch, "CONNECT_TIMEOUT_S", 1)
    (tmp_path / "case").mkdir()
    with pytest.raises(InputError, match="no Dask scheduler at 'tcp://127.0.0.1:9'"):
        batch.run_batch([tmp_path / "case"], tmp_path / "b", methods=("cpd",),
                        scheduler="tcp://127.0.0.1:9")
    code = _main(monkeypatch, "batch", str(tmp_path / "case"), "--out", str(tmp_path / "b"),
                 "--method", "cpd", "--scheduler", "nonsense://x")
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--scheduler" in err, err


def test_a_task_lost_on_the_cluster_is_a_failed_case(tmp_path, monkeypatch):
    """What `KilledWorker` (a case that took down every worker it ran on) comes to."""
    import dask.distributed

    import colonmatch.run.batch as batch

    cluster = dask.distributed.LocalCluster       # threads in this process: starts in a second
    monkeypatch.setattr(dask.distributed, "LocalCluster",
                        lambda host, **kw: cluster(**{**kw, "processes": False}))

    def dies(job, *_):
        raise RuntimeError(f"worker died running {job.case.name}")

    monkeypatch.setattr(batch, "_run_one", dies)
    for c in ("a", "b"):
        (tmp_path / c).mkdir()
    r = batch.run_batch([tmp_path / "a", tmp_path / "b"], tmp_path / "out", methods=("cpd",),
                        progress=False)
    assert (r.n_done, r.n_failed) == (0, 2)
    assert sorted(f.reason for f in r.failures) == [
        f"failed on the cluster: RuntimeError: worker died running {c}" for c in ("a", "b")]
    rows = list(csv.DictReader(open(r.table)))
    assert sorted(row["case"] for row in rows) == ["a", "b"]


# ----- slow: a scheduler and two workers, real processes -----

@pytest.fixture(scope="module")
def cases(tmp_path_factory) -> Path:
    """Three small phantoms (coarse CT, 12 frames) in ``ROOT/c0``, ``c1``, ``c2``."""
    from colonmatch.phantom import make_phantom

    root = tmp_path_factory.mktemp("cases")
    for seed, name in enumerate(CASES):
        make_phantom(root / name, seed=seed, preset="paper" if seed == 0 else "random",
                     width=320, height=90, n_frames=12, spacing_mm=(1.4, 1.4, 2.0), progress=False)
    return root


@pytest.fixture(scope="module")
def local_run(cases, tmp_path_factory) -> Path:
    """The same cases through ``run_batch`` on a LocalCluster: what the cluster must give."""
    from colonmatch.run.batch import run_batch

    out = tmp_path_factory.mktemp("local") / "batch"
    r = run_batch([cases / c for c in CASES], out, methods=("cpd",), poses=("gt",), processes=2,
                  progress=False, settings=_small_settings())
    assert (r.n_done, r.n_failed) == (3, 0), r.failures
    return out


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture
def cluster(tmp_path):
    c = None
    try:
        c = Cluster(tmp_path / "cluster", n_workers=2)
        yield c
    finally:
        procs = [] if c is None else c.procs
        if c is not None:
            c.stop()
        alive = [p.args for p in procs if _group_alive(p.pid)]
        assert not alive, f"outlived the test: {alive}"


def _same_results(batch: Path, local: Path) -> None:
    """Each case's scores.csv byte for byte (cpd is deterministic), results.csv but the time."""
    for c in CASES:
        name = f"{c}__gt"
        assert (batch / "cases" / name / "score" / "scores.csv").read_bytes() == \
            (local / "cases" / name / "score" / "scores.csv").read_bytes(), c

    def no_time(table: Path) -> list[dict]:
        return [{k: v for k, v in r.items() if k != "time_s"} for r in csv.DictReader(open(table))]

    assert no_time(batch / "results.csv") == no_time(local / "results.csv")
    assert [r["status"] for r in csv.DictReader(open(batch / "results.csv"))] == ["ok"] * 3


def _complete(batch: Path) -> None:
    """Every case folder finished and whole; no temporary folder left beside them."""
    for c in CASES:
        res = batch / "cases" / f"{c}__gt"
        for f in ("run.json", "report.md", "score/scores.csv", "score/summary.json",
                  "ctc/patches.npz", "recon/cloud.ply", "crop/cloud.ply"):
            assert (res / f).is_file(), (c, f)
    left = [p.name for p in (batch / "cases").iterdir() if p.name.startswith(".")]
    assert left == [], left


@pytest.mark.slow
def test_batch_on_a_scheduler_equals_a_local_run(cases, local_run, cluster, tmp_path, monkeypatch):
    import colonmatch.run.batch as batch

    # The command line as a user types it, from the cases' folder with relative paths (the
    # workers start elsewhere); only the CTC's patch count is made smaller.
    monkeypatch.setattr(batch, "run_batch",
                        functools.partial(batch.run_batch, settings=_small_settings()))
    monkeypatch.chdir(cases)
    out = tmp_path / "dist"
    code = _main(monkeypatch, "batch", *CASES, "--out", str(out), "--scheduler", cluster.address,
                 "--method", "cpd", "--poses", "gt")
    assert code == 0, cluster.logs()
    _same_results(out, local_run)
    _complete(out)
    assert cluster.n_workers() == 2          # the client closed, the cluster is not its own


@pytest.mark.slow
def test_batch_survives_a_worker_killed_mid_case(cases, local_run, cluster, tmp_path):
    from colonmatch.run.batch import run_batch

    out = tmp_path / "killed"
    result: dict = {}

    def go():
        try:
            result["r"] = run_batch([cases / c for c in CASES], out, methods=("cpd",),
                                    poses=("gt",), scheduler=cluster.address, progress=False,
                                    settings=_small_settings())
        except BaseException as exc:
            result["error"] = exc

    t = threading.Thread(target=go)
    t.start()
    # Both workers are inside a case when both have a temporary result folder.
    t0 = time.monotonic()
    parts: list[Path] = []
    while len(parts) < 2:
        assert t.is_alive() and time.monotonic() - t0 < 180, (result, cluster.logs())
        time.sleep(0.05)
        parts = sorted((out / "cases").glob(".*.part")) if (out / "cases").is_dir() else []
    cluster.kill(cluster.workers[0])
    assert any(p.exists() for p in parts)              # the dead worker's, half-written
    t.join(timeout=240)
    assert not t.is_alive(), cluster.logs()
    assert "error" not in result, result
    r = result["r"]
    assert (r.n_done, r.n_skipped, r.n_failed) == (3, 0, 0), r.failures
    assert cluster.n_workers() == 1
    assert not any(p.exists() for p in parts)          # the lost attempt's folder is gone
    _complete(out)
    _same_results(out, local_run)

"""`colonmatch batch`: --processes are Dask worker processes, --workers threads per case (as
everywhere else); neither starts anything here (run_batch is a stand-in)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from colonmatch.cli import _register, app
from colonmatch.run.settings import RunSettings

_register()


class _Called(Exception):
    """Raised by the stand-in for run_batch once it has seen its arguments."""


@pytest.mark.parametrize("extra, processes, settings", [
    ([], 1, None),                                         # the library's own settings
    (["--processes", "3"], 3, None),
    (["--processes", "2", "--workers", "4"], 2, RunSettings().with_workers(4)),
])
def test_processes_and_workers_reach_the_batch(monkeypatch, extra, processes, settings):
    seen = []

    def stand_in(cases, out, **kw):
        seen.append(kw)
        raise _Called

    monkeypatch.setattr("colonmatch.run.batch.run_batch", stand_in)
    result = CliRunner().invoke(app, ["batch", "case", "--out", "o", *extra])
    assert isinstance(result.exception, _Called), result.output
    assert seen[0]["processes"] == processes and "workers" not in seen[0]
    assert seen[0].get("settings") == settings
    if settings is not None:
        assert seen[0]["settings"].score.workers == 4 and seen[0]["settings"].recon.sweep.threads == 4


def test_batch_library_keyword_is_processes():
    import inspect

    from colonmatch.run.batch import run_batch

    params = inspect.signature(run_batch).parameters
    assert params["processes"].default == 1 and "workers" not in params

"""The commands' defaults are the library's: `colonmatch X` with no options runs what its
Python twin runs with no arguments (docs/design.md: the CLI is a thin layer over the library).

Two views of the same contract: each option's declared default against the settings field it
sets, and the call the command makes, with no options, against the library function's own
defaults (which also catches what a command's body adds, e.g. ``--method`` left out).
"""

from __future__ import annotations

import inspect

import pytest
import typer
from typer.testing import CliRunner

from colonmatch.cli import _register, app
from colonmatch.ctc import extract_ctc
from colonmatch.recon import reconstruct
from colonmatch.run import run_case
from colonmatch.scoring import score_to_dir

_register()


def _library_default(fn, name: str):
    return inspect.signature(fn).parameters[name].default


def _option_defaults(command: str) -> dict:
    params = typer.main.get_command(app).commands[command].params
    return {p.name: p.default for p in params}


def _expected_option_defaults(command: str) -> dict:
    """Option name -> the library value it must default to (None: the library decides)."""
    if command == "ctc":
        s = _library_default(extract_ctc, "settings")
        return {"patches": s.n_patches, "patch_radius": None, "air_threshold": None,
                "annotations": _library_default(extract_ctc, "annotations"),
                "seed_point": _library_default(extract_ctc, "seed_point_mm"),
                "overwrite": _library_default(extract_ctc, "overwrite")}
    if command == "reconstruct":
        s = _library_default(reconstruct, "settings")
        return {"views": s.sweep.n_views, "planes": s.sweep.n_planes, "cost": s.sweep.cost,
                "depth_range": s.sweep.depth_range, "stride": s.ref_stride, "seed": s.seed,
                "poses": _library_default(reconstruct, "poses"),
                "overwrite": _library_default(reconstruct, "overwrite"),
                "record_paths": _library_default(reconstruct, "record_paths")}
    if command == "score":
        s = _library_default(score_to_dir, "settings")
        return {"seed": s.seed, "workers": s.workers,
                "overwrite": _library_default(score_to_dir, "overwrite")}
    if command == "run":
        s = _library_default(run_case, "settings")
        return {"poses": s.poses, "overwrite": _library_default(run_case, "overwrite"),
                "record_paths": _library_default(run_case, "record_paths")}
    raise AssertionError(command)


@pytest.mark.parametrize("command", ["ctc", "reconstruct", "score", "run"])
def test_option_defaults_are_the_library_settings(command):
    declared = _option_defaults(command)
    expected = _expected_option_defaults(command)
    assert {k: declared[k] for k in expected} == expected


class _Called(Exception):
    """Raised by the stand-in for the library function once it has recorded its call."""


# Command line with only the required arguments (nothing is read: the call is caught), the
# library function it must call, and that function's arguments the command may set otherwise.
CALLS = {
    "ctc": (["ctc", "ct.nii.gz", "--out", "o"], "colonmatch.ctc.extract_ctc", extract_ctc, ()),
    "reconstruct": (["reconstruct", "frames", "--intrinsics", "k.json", "--out", "o"],
                    "colonmatch.recon.reconstruct", reconstruct, ()),
    "score": (["score", "cloud.ply", "ctc", "--out", "o"], "colonmatch.scoring.score_to_dir",
              score_to_dir, ()),
    "run": (["run", "case", "--out", "o"], "colonmatch.run.run_case", run_case, ("echo",)),
}


@pytest.mark.parametrize("command", sorted(CALLS))
def test_command_without_options_calls_the_library_with_its_defaults(command, monkeypatch):
    args, target, fn, free = CALLS[command]
    calls = []

    def stand_in(*a, **kw):
        calls.append(inspect.signature(fn).bind(*a, **kw).arguments)
        raise _Called

    monkeypatch.setattr(target, stand_in)
    result = CliRunner().invoke(app, args)
    assert isinstance(result.exception, _Called), result.output
    passed = calls[0]
    defaults = {name: p.default for name, p in inspect.signature(fn).parameters.items()
                if p.default is not inspect.Parameter.empty and name not in free}
    assert {k: passed.get(k, v) for k, v in defaults.items()} == defaults

"""The result folder's own records: ``run.json`` and ``paper_figures.json`` (docs/formats.md).

``run.json`` (:class:`RunRecord`) says what ``colonmatch run`` did: the case and its inputs,
the scale rule, the resolved :class:`RunSettings` and the timings. It loads back into the same
classes, so a result can be run again with exactly its settings
(``run_case(case, out, settings=load_run_record(old).settings)``, ``colonmatch run CASE
--config OLD/run.json``). ``paper_figures.json`` holds the paper's yardsticks per method
(:class:`colonmatch.scoring.answers.PaperFigures`). A record written before a field existed
loads with that field's default (:mod:`colonmatch.settings`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from colonmatch.errors import InputError
from colonmatch.run.settings import RunSettings
from colonmatch.scoring.answers import PaperFigures

RUN_FILE = "run.json"
FIGURES_FILE = "paper_figures.json"


@dataclasses.dataclass(frozen=True)
class RunInputs:
    """The case's input files as the case folder names them (``ct.nii.gz``, ``frames``), or
    None where the run had none (:func:`colonmatch.io.paths.recorded_path`)."""

    ct: str | None = None
    frames: str | None = None
    intrinsics: str | None = None
    poses: str | None = None
    annotations: str | None = None
    truth: str | None = None
    lumen_mask: str | None = None

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """What ``colonmatch run`` did: its inputs, the resolved settings, the timings.

    Paths are named by :func:`colonmatch.io.paths.recorded_path` (absolute only when the run
    was asked to record them): read them with :meth:`path`, never as they stand.

    Attributes:
        case: the case folder, as the result folder names it (``../case``, ``..``, or its
            name alone when it lies elsewhere).
        inputs: the case's input files, as the case folder names them.
        metric: whether the OC cloud was taken as metric (scale fixed in scoring).
        settings: the resolved settings; a given pose file (``settings.poses``) is named as
            ``inputs.poses`` is.
        timings_s: stage → seconds.
        rescored: method → the settings fingerprint it was last rescored with
            (:func:`colonmatch.run.rescore.method_fingerprint`).
    """

    case: str
    inputs: RunInputs
    metric: bool
    settings: RunSettings
    timings_s: dict[str, float]
    rescored: dict[str, str] = dataclasses.field(default_factory=dict)

    def path(self, name: str, result_dir: str | Path, *,
             case_dir: str | Path | None = None) -> Path | None:
        """The input ``name`` (``case`` or a field of :class:`RunInputs`) of the run in
        ``result_dir``, as a path to open; None when the run had none.

        Args:
            case_dir: where the case folder is, when the caller knows (a batch does): it
                replaces the recorded one, which names only the folder when it lay elsewhere.
                The path may not exist: a case recorded by name alone is looked for in
                ``result_dir``.
        """
        from colonmatch.io.paths import resolve_recorded

        case = (Path(case_dir).resolve() if case_dir is not None
                else resolve_recorded(self.case, result_dir))
        if name == "case":
            return case
        if name not in RunInputs.names():
            raise KeyError(f"no input {name!r} in run.json; valid: case, "
                           f"{', '.join(RunInputs.names())}")
        given = getattr(self.inputs, name)
        return None if given is None else resolve_recorded(given, case)


def write_run_record(folder: str | Path, record: RunRecord) -> None:
    """``folder/run.json`` (atomically)."""
    _write_json(Path(folder) / RUN_FILE, record)


def load_run_record(folder: str | Path) -> RunRecord:
    """The :class:`RunRecord` of a result folder (or of its ``run.json`` given directly).

    Raises:
        InputError: naming the folder when it has no run.json (not a finished run), or the
            file when it is not a run record.
    """
    from colonmatch.settings import from_dict, load_json

    path = Path(folder)
    if path.is_dir():
        path = path / RUN_FILE
        if not path.is_file():
            raise InputError(Path(folder), "no run.json: not a finished run folder")
    raw = load_json(path)
    if not isinstance(raw, dict):
        raise InputError(path, "not a run record (expected an object)")
    if "case" in raw and not isinstance(raw["case"], str):
        raise InputError(path, f"'case' is not a path ({raw['case']!r})")
    try:
        return from_dict(RunRecord, raw, source=path)
    except InputError as exc:          # a setting's own check names the setting
        why = exc.problem if exc.source == str(path) else str(exc)
        raise InputError(path, f"not a run record ({why})") from None


def write_paper_figures(folder: str | Path, figures: Sequence[PaperFigures]) -> None:
    """``folder/paper_figures.json`` (atomically): one :class:`PaperFigures` per method."""
    _write_json(Path(folder) / FIGURES_FILE, tuple(figures))


def load_paper_figures(folder: str | Path) -> tuple[PaperFigures, ...]:
    from colonmatch.settings import read_json

    return read_json(tuple[PaperFigures, ...], Path(folder) / FIGURES_FILE)


def _write_json(path: Path, obj) -> None:
    from colonmatch.io.atomic import atomic_path
    from colonmatch.settings import to_json

    with atomic_path(path) as tmp:
        tmp.write_text(to_json(obj), encoding="utf-8")

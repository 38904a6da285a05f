"""The score folder's files (docs/formats.md): ``scores.csv``, ``transforms.npz``, ``summary.json``.

This module is the one owner of what scoring leaves on disk, with one ``write_*`` / ``load_*``
pair for the CLI, ``run``, ``batch``, ``rescore``, the report and the viewer. The table it
writes is :class:`colonmatch.scoring.table.ScoreTable`; the answers drawn from it are worked
out once, in :mod:`colonmatch.scoring.answers`. ``summary.json`` also holds the settings each
method was scored with (:func:`load_score_settings`), from which ``colonmatch score --config``
scores again.
"""

from __future__ import annotations

import csv
import dataclasses
import zipfile
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.registration.settings import ScoreSettings
from colonmatch.scoring.answers import MethodSummary, summarise_table
from colonmatch.scoring.table import MethodScores, ScoreTable

SCORES_COLUMNS = ("patch_id", "method", "sigma", "rank", "sigma_over_min", "cx", "cy", "cz",
                  "label", "polyp_id", "fitness")
SUMMARY_FILE = "summary.json"


@dataclasses.dataclass(frozen=True)
class ScoreSummary:
    """``summary.json``: each method's answers and the settings it was scored with."""

    methods: dict[str, MethodSummary]
    settings: dict[str, ScoreSettings] = dataclasses.field(default_factory=dict)


def write_score_dir(folder: str | Path, table: ScoreTable) -> None:
    """Write the three files of a score folder into ``folder`` (the caller makes it atomic).

    σ is written in full (the shortest text that reads back as the same float), so that a
    table read back ranks, summarises and rewrites exactly as the one in memory did.
    """
    from colonmatch.settings import to_json

    folder = Path(folder)
    with open(folder / "scores.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(SCORES_COLUMNS)
        for m in table.methods:
            rank, ratio = m.rank, m.sigma_over_min
            for i, c in enumerate(np.asarray(table.centers_mm, float)):
                w.writerow([i, m.name, repr(float(m.sigma[i])), int(rank[i]), f"{ratio[i]:.6g}",
                            f"{c[0]:.4f}", f"{c[1]:.4f}", f"{c[2]:.4f}", str(table.labels[i]),
                            int(table.polyp_ids[i]), f"{m.fitness[i]:.4f}"])
    np.savez_compressed(folder / "transforms.npz",
                        **{m.name: m.T_ct_oc for m in table.methods if m.T_ct_oc is not None})
    summary = ScoreSummary(methods=summarise_table(table), settings=table.settings)
    (folder / SUMMARY_FILE).write_text(to_json(summary), encoding="utf-8")


def load_score_dir(folder: str | Path, *, n_patches: int | None = None,
                   notes: list[str] | None = None) -> ScoreTable:
    """Read a score folder back into a :class:`ScoreTable`.

    Every method must give a finite, non-negative σ for each of the P patches exactly once
    (P = ``n_patches`` when given). A missing ``transforms.npz`` or ``summary.json`` is
    allowed when ``notes`` is given (the fact is appended to it); a present but corrupt file
    raises :class:`InputError` naming it.
    """
    folder = Path(folder)
    rows = _read_scores_csv(folder / "scores.csv")
    P = n_patches if n_patches is not None else 1 + max(int(r["patch_id"]) for r in rows)
    by_method: dict[str, dict[int, dict]] = {}
    for lineno, r in enumerate(rows, 2):
        i = int(r["patch_id"])
        if not 0 <= i < P:
            raise InputError(folder / "scores.csv", f"line {lineno}: patch_id {i} outside the "
                             f"{P} CTC patches")
        if i in by_method.setdefault(r["method"], {}):
            raise InputError(folder / "scores.csv", f"line {lineno}: patch {i} of "
                             f"{r['method']!r} given twice")
        by_method[r["method"]][i] = r
    first = next(iter(by_method.values()))
    for name, got in by_method.items():
        if len(got) != P:
            raise InputError(folder / "scores.csv", f"method {name!r} has {len(got)} of the {P} "
                             "patches (a truncated table?)")
    transforms = _read_transforms(folder / "transforms.npz", P, notes)
    summary = _read_summary(folder / SUMMARY_FILE, notes)
    methods = tuple(MethodScores(
        name=name, sigma=np.array([float(got[i]["sigma"]) for i in range(P)]),
        fitness=np.array([float(got[i]["fitness"]) for i in range(P)]),
        T_ct_oc=transforms.get(name),
        time_s=summary.methods[name].time_s if name in summary.methods else float("nan"))
        for name, got in by_method.items())
    for m in methods:
        if m.T_ct_oc is None and notes is not None and transforms:
            notes.append(f"no transforms for {m.name!r} in transforms.npz")
    return ScoreTable(methods, np.array([[float(first[i][c]) for c in ("cx", "cy", "cz")]
                                         for i in range(P)]),
                      np.array([first[i]["label"] for i in range(P)], "<U8"),
                      np.array([int(first[i]["polyp_id"]) for i in range(P)], np.int64),
                      summary.settings)


def load_summary(folder: str | Path) -> dict[str, MethodSummary]:
    """summary.json's answers: method → :class:`colonmatch.scoring.answers.MethodSummary`."""
    return _read_summary(Path(folder) / SUMMARY_FILE, None).methods


def load_score_settings(path: str | Path) -> dict[str, ScoreSettings]:
    """method → the :class:`ScoreSettings` it was scored with, from a score folder or its
    summary.json: what ``score_to_dir(..., settings=...)`` takes to score again."""
    path = Path(path)
    if path.is_dir():
        path = path / SUMMARY_FILE
    settings = _read_summary(path, None).settings
    if not settings:
        raise InputError(path, "records no scoring settings")
    return settings


def _read_scores_csv(path: Path) -> list[dict]:
    if not path.is_file():
        raise InputError(path, "missing: the σ table")
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            missing = [c for c in SCORES_COLUMNS if c not in (reader.fieldnames or ())]
            if missing:
                raise InputError(path, f"not a scores table: missing column(s) {', '.join(missing)}")
            rows = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(path, f"unreadable scores table ({exc})") from None
    if not rows:
        raise InputError(path, "the scores table has no rows")
    for lineno, r in enumerate(rows, 2):
        try:
            int(r["patch_id"]), int(r["polyp_id"])
            vals = [float(r[c]) for c in ("sigma", "fitness", "cx", "cy", "cz")]
        except (TypeError, ValueError):
            raise InputError(path, f"line {lineno}: a number column is not a number") from None
        if not np.isfinite(vals).all() or vals[0] < 0:
            raise InputError(path, f"line {lineno}: σ and coordinates must be finite, σ ≥ 0")
    return rows


def _read_transforms(path: Path, P: int, notes: list[str] | None) -> dict[str, np.ndarray]:
    if not path.is_file():
        if notes is None:
            raise InputError(path, "missing: the fitted transforms")
        notes.append(f"no {path.name}: the OC cloud cannot be registered onto patches")
        return {}
    try:
        with np.load(path, allow_pickle=False) as z:
            T = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(path, f"unreadable transforms ({type(exc).__name__}: {exc})") from None
    for name, t in T.items():
        if t.shape != (P, 4, 4) or not np.isfinite(t).all():
            raise InputError(path, f"{name!r}: expected ({P}, 4, 4) finite transforms, "
                             f"got shape {t.shape}")
    return T


def _read_summary(path: Path, notes: list[str] | None) -> ScoreSummary:
    from colonmatch.settings import read_json

    if not path.is_file():
        if notes is None:
            raise InputError(path, "missing: the score summary")
        notes.append(f"no {path.name}")
        return ScoreSummary(methods={})
    return read_json(ScoreSummary, path)

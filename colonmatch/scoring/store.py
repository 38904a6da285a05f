"""The score folder's files and the answers read from them (docs/formats.md).

This module is the one owner of what scoring leaves on disk: ``scores.csv``,
``transforms.npz`` and ``summary.json`` in a score folder, ``paper_figures.json`` and
``run.json`` in a result folder, each with one ``write_*`` / ``load_*`` pair, for the CLI,
``run``, ``batch``, ``rescore``, the report and the viewer. The answers drawn from them (the
summary, the correct patch, the paper's Table 1, the target polyp) are worked out once, in
:mod:`colonmatch.scoring.answers`; the rank from σ is :func:`rank_of`.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError

SCORES_COLUMNS = ("patch_id", "method", "sigma", "rank", "sigma_over_min", "cx", "cy", "cz",
                  "label", "polyp_id", "fitness")


def rank_of(sigma: np.ndarray) -> np.ndarray:
    """(P,) int ranks of σ, 1 = lowest; ties keep patch order, NaN ranks last."""
    sigma = np.asarray(sigma, float)
    r = np.empty(len(sigma), np.int64)
    r[np.argsort(np.where(np.isfinite(sigma), sigma, np.inf), kind="stable")] = np.arange(
        1, len(sigma) + 1)
    return r


@dataclasses.dataclass(frozen=True)
class MethodScores:
    """One method's results over the P patches.

    Attributes:
        name: the method (``matcher``, ``cpd``, ...).
        sigma: (P,) matching cost in CTC mm (DESIGN.md's σ).
        fitness: (P,) share of the OC cloud within the inlier distance of the patch.
        T_ct_oc: (P, 4, 4) the fitted similarity CT ← OC per patch, or None when not stored.
        time_s: wall time of the method over all patches.
    """

    name: str
    sigma: np.ndarray
    fitness: np.ndarray
    T_ct_oc: np.ndarray | None
    time_s: float

    @property
    def rank(self) -> np.ndarray:
        return rank_of(self.sigma)

    @property
    def sigma_over_min(self) -> np.ndarray:
        return self.sigma / np.nanmin(self.sigma)

    @property
    def best(self) -> int:
        """Patch index of the lowest σ."""
        return int(np.argmin(self.rank))

    def top(self, k: int) -> np.ndarray:
        """(≤ k,) patch indices, lowest σ first."""
        return np.argsort(self.rank, kind="stable")[:k]


@dataclasses.dataclass(frozen=True)
class ScoreTable:
    """Every method's σ per patch, with the patches' identity and the settings as run."""

    methods: tuple[MethodScores, ...]
    centers_mm: np.ndarray          # (P, 3) CT physical mm
    labels: np.ndarray              # (P,) polyp / fold / wall
    polyp_ids: np.ndarray           # (P,) -1 when none
    settings: dict                  # method → its resolved ScoreSettings (JSON)

    @property
    def method_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.methods)

    def __getitem__(self, method: str) -> MethodScores:
        for m in self.methods:
            if m.name == method:
                return m
        raise KeyError(f"unknown method {method!r}; valid: {', '.join(self.method_names)}")

    def replaced(self, other: ScoreTable) -> ScoreTable:
        """This table with ``other``'s methods added or replacing those of the same name."""
        new = {m.name: m for m in other.methods}
        kept = tuple(new.pop(m.name, m) for m in self.methods)
        return dataclasses.replace(self, methods=kept + tuple(new.values()),
                                   settings={**self.settings, **other.settings})

    def summary(self) -> dict:
        """method → :class:`colonmatch.scoring.answers.MethodSummary`."""
        from colonmatch.scoring.answers import summarise

        return {m.name: summarise(m, self.polyp_ids) for m in self.methods}


# ----- score folder: scores.csv, transforms.npz, summary.json -----

def write_score_dir(folder: str | Path, table: ScoreTable) -> None:
    """Write the three files of a score folder into ``folder`` (the caller makes it atomic).

    σ is written in full (the shortest text that reads back as the same float), so that a
    table read back ranks, summarises and rewrites exactly as the one in memory did.
    """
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
    summary = {"methods": {name: dataclasses.asdict(s) for name, s in table.summary().items()},
               "settings": table.settings}
    (folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")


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
    summary = _read_summary(folder / "summary.json", notes)
    methods = tuple(MethodScores(
        name=name, sigma=np.array([float(got[i]["sigma"]) for i in range(P)]),
        fitness=np.array([float(got[i]["fitness"]) for i in range(P)]),
        T_ct_oc=transforms.get(name),
        time_s=float(summary.get("methods", {}).get(name, {}).get("time_s", float("nan"))))
        for name, got in by_method.items())
    for m in methods:
        if m.T_ct_oc is None and notes is not None and transforms:
            notes.append(f"no transforms for {m.name!r} in transforms.npz")
    return ScoreTable(methods, np.array([[float(first[i][c]) for c in ("cx", "cy", "cz")]
                                         for i in range(P)]),
                      np.array([first[i]["label"] for i in range(P)], "<U8"),
                      np.array([int(first[i]["polyp_id"]) for i in range(P)], np.int64),
                      summary.get("settings", {}))


def load_summary(folder: str | Path) -> dict:
    """summary.json's answers: method → :class:`colonmatch.scoring.answers.MethodSummary`."""
    raw = _read_summary(Path(folder) / "summary.json", None)
    try:
        return {name: _summary_from_json(s) for name, s in raw["methods"].items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(Path(folder) / "summary.json", f"not a score summary ({exc!r})") from None


def _summary_from_json(s: dict):
    from colonmatch.scoring.answers import Answer, Candidate, MethodSummary, Verdict

    wp, v = s["which_polyp"], s.get("verdict")
    return MethodSummary(
        method=s["method"], sigma_min_mm=float(s["sigma_min_mm"]),
        best_patch=Answer(**s["best_patch"]), which_polyp=Answer(**wp) if wp else None,
        candidates=tuple(Candidate(**c) for c in s["candidates"]), time_s=float(s["time_s"]),
        probability_temperature=float(s["probability_temperature"]),
        verdict=Verdict(**v) if v else None)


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


def _read_summary(path: Path, notes: list[str] | None) -> dict:
    if not path.is_file():
        if notes is None:
            raise InputError(path, "missing: the score summary")
        notes.append(f"no {path.name}")
        return {}
    out = _read_json(path)
    if not isinstance(out, dict) or not isinstance(out.get("methods", {}), dict):
        raise InputError(path, "not a score summary (expected an object with 'methods')")
    return out


# ----- result folder: paper_figures.json, run.json -----

def write_paper_figures(folder: str | Path, figures: Sequence) -> None:
    """paper_figures.json (atomically): :class:`colonmatch.scoring.answers.PaperFigures` list."""
    _write_json(Path(folder) / "paper_figures.json", [dataclasses.asdict(f) for f in figures])


def load_paper_figures(folder: str | Path) -> tuple:
    from colonmatch.scoring.answers import PaperFigures

    path = Path(folder) / "paper_figures.json"
    raw = _read_json(path)
    try:
        return tuple(PaperFigures(**{**f, "polyp_sigma_mm": _int_keys(f["polyp_sigma_mm"]),
                                     "polyp_ratio": _int_keys(f["polyp_ratio"])}) for f in raw)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, f"not the paper's figures ({exc!r})") from None


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """What ``colonmatch run`` did: its inputs, the resolved settings, the timings.

    Paths are named by :func:`colonmatch.io.paths.recorded_path` (absolute only when the run
    was asked to record them): read them with :meth:`path`, never as they stand.

    Attributes:
        case: the case folder, as the result folder names it (``../case``, ``..``, or its
            name alone when it lies elsewhere).
        inputs: input name (ct, frames, intrinsics, poses, annotations, truth) → path as the
            case folder names it (``ct.nii.gz``), or None.
        metric: whether the OC cloud was taken as metric (scale fixed in scoring).
        settings: the resolved RunSettings (JSON).
        timings_s: stage → seconds.
        rescored: method → the settings fingerprint it was last rescored with.
    """

    case: str
    inputs: dict
    metric: bool
    settings: dict
    timings_s: dict
    rescored: dict = dataclasses.field(default_factory=dict)

    def path(self, name: str, result_dir: str | Path, *,
             case_dir: str | Path | None = None) -> Path | None:
        """The input ``name`` (``case`` or a key of :attr:`inputs`) of the run in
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
        if name not in self.inputs:
            raise KeyError(f"no input {name!r} in run.json; valid: case, "
                           f"{', '.join(self.inputs)}")
        given = self.inputs[name]
        return None if given is None else resolve_recorded(given, case)


def write_run_record(folder: str | Path, record: RunRecord) -> None:
    """run.json (atomically)."""
    _write_json(Path(folder) / "run.json", dataclasses.asdict(record))


def load_run_record(folder: str | Path) -> RunRecord:
    path = Path(folder) / "run.json"
    if not path.is_file():
        raise InputError(Path(folder), "no run.json: not a finished run folder")
    raw = _read_json(path)
    try:
        return RunRecord(**raw)
    except TypeError as exc:
        raise InputError(path, f"not a run record ({exc})") from None


def _write_json(path: Path, obj) -> None:
    from colonmatch.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, default=str) + "\n", encoding="utf-8")


def _int_keys(d: dict) -> dict:
    return {int(k): v for k, v in d.items()}


def _read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, f"corrupt JSON ({exc})") from None

"""The answers a score table gives: per method the best patch and the best reported polyp
with margin and probability, the correct patch, the paper's Table 1, the target polyp.

Worked out here once for every consumer (CLI, ``run``, ``batch``, ``rescore``, the report, the
viewer) from the table of :mod:`colonmatch.scoring.table`; the files they are kept in belong
to :mod:`colonmatch.scoring.store` (``summary.json``) and :mod:`colonmatch.run.record`
(``paper_figures.json``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from colonmatch.scoring.table import MethodScores, ScoreTable

TEMPERATURE = 0.1        # of the softmax over log σ that gives an answer's probability

# The verdict's confidence: P(right) = 1 / (1 + exp(-(a x + b + c [abstention]))), with
# x = ln(σ_rival / σ_best): a logistic fit per method on the benchmark suite's tracked runs
# (30 polyp views, 3 fold views; `benchmarks/bench_calibration.py`, which prints the fit and
# the reliability table). An abstention has its own offset c: on the suite most of them
# were polyp views whose reconstruction or fit failed, not folds. Methods not listed get no
# confidence.
CALIBRATION: dict[str, tuple[float, float, float]] = {
    "matcher": (8.274, 1.665, -2.026),
    "cpd": (11.02, 3.971, -7.602),
}


@dataclasses.dataclass(frozen=True)
class Answer:
    """The lowest σ among some patches, its margin to the runner-up and its probability
    (a softmax over -log(σ / σ_min) / TEMPERATURE)."""

    patch_id: int
    sigma_mm: float
    runner_up_patch_id: int | None
    margin: float | None            # σ_runner-up / σ_best - 1
    probability: float
    rank_among_all: int
    polyp_id: int | None            # the reported polyp of that patch, None for a fold/wall


@dataclasses.dataclass(frozen=True)
class Candidate:
    patch_id: int
    polyp_id: int
    sigma_mm: float
    rank: int
    sigma_over_min: float


@dataclasses.dataclass(frozen=True)
class Verdict:
    """The one answer to "which reported polyp is the scope looking at?": the reported polyp
    whose patch has the lowest σ of all patches, or none when a fold or wall patch fits
    better than every polyp ("no reported polyp in view": an abstention, not a guess).

    ``log_ratio`` = ln(σ_rival / σ_best), the rival being the best patch that would give
    another answer (for polyp k: the best patch not of polyp k; for none: the best polyp
    patch). ``confidence`` is its calibrated probability of being right (:data:`CALIBRATION`;
    None for a method not calibrated, 1.0 when no polyp was reported at all).
    """

    polyp_id: int | None
    patch_id: int
    rival_patch_id: int | None
    log_ratio: float | None
    confidence: float | None

    @property
    def text(self) -> str:
        what = "no reported polyp in view" if self.polyp_id is None else f"polyp {self.polyp_id}"
        return what if self.confidence is None else f"{what} (confidence {self.confidence:.2f})"


def verdict(method: str, sigma: np.ndarray, polyp_ids: np.ndarray) -> Verdict:
    """The :class:`Verdict` of one method's σ over every patch (P,), polyp ids (P,; -1: none)."""
    sigma, polyp_ids = np.asarray(sigma, float), np.asarray(polyp_ids)
    best = int(np.argmin(sigma))
    pid = int(polyp_ids[best])
    rivals = np.flatnonzero(polyp_ids != pid) if pid >= 0 else np.flatnonzero(polyp_ids >= 0)
    if not len(rivals):
        return Verdict(pid if pid >= 0 else None, best, None, None, 1.0)
    rival = int(rivals[np.argmin(sigma[rivals])])
    x = float(np.log(sigma[rival] / sigma[best]))
    abc = CALIBRATION.get(method)
    p = None if abc is None else float(
        1.0 / (1.0 + np.exp(-(abc[0] * x + abc[1] + abc[2] * (pid < 0)))))
    return Verdict(pid if pid >= 0 else None, best, rival, x, p)


@dataclasses.dataclass(frozen=True)
class MethodSummary:
    """Per method: "where on the colon?" (all patches) and "which reported polyp?"."""

    method: str
    sigma_min_mm: float
    best_patch: Answer
    which_polyp: Answer | None      # None when no polyp was reported
    candidates: tuple[Candidate, ...]
    time_s: float
    probability_temperature: float = TEMPERATURE
    verdict: Verdict | None = None  # None only in a summary.json written before verdicts


def _answer(m: MethodScores, idx: np.ndarray, polyp_ids: np.ndarray) -> Answer:
    s = m.sigma[idx]
    order = np.argsort(s, kind="stable")
    best = int(idx[order[0]])
    logit = -np.log(s / s.min()) / TEMPERATURE
    p = np.exp(logit - logit.max())
    p /= p.sum()
    pid = int(polyp_ids[best])
    return Answer(patch_id=best, sigma_mm=float(s[order[0]]),
                  runner_up_patch_id=int(idx[order[1]]) if len(s) > 1 else None,
                  margin=float(s[order[1]] / s[order[0]] - 1) if len(s) > 1 else None,
                  probability=float(p[order[0]]), rank_among_all=int(m.rank[best]),
                  polyp_id=pid if pid >= 0 else None)


def summarise(m: MethodScores, polyp_ids: np.ndarray) -> MethodSummary:
    polyp_ids = np.asarray(polyp_ids)
    polyp_idx = np.flatnonzero(polyp_ids >= 0)
    rank, ratio = m.rank, m.sigma_over_min
    return MethodSummary(
        method=m.name, sigma_min_mm=float(np.min(m.sigma)),
        best_patch=_answer(m, np.arange(len(m.sigma)), polyp_ids),
        which_polyp=_answer(m, polyp_idx, polyp_ids) if len(polyp_idx) else None,
        candidates=tuple(Candidate(int(i), int(polyp_ids[i]), float(m.sigma[i]), int(rank[i]),
                                   float(ratio[i])) for i in polyp_idx),
        time_s=float(m.time_s), verdict=verdict(m.name, m.sigma, polyp_ids))


def summarise_table(table: ScoreTable) -> dict[str, MethodSummary]:
    """method → :class:`MethodSummary`, for every method of ``table`` in its order."""
    return {m.name: summarise(m, table.polyp_ids) for m in table.methods}


def describe(s: MethodSummary) -> str:
    """One line: the verdict, the best patch with its margin, and the best polyp."""
    b, w = s.best_patch, s.which_polyp
    line = f"{s.verdict.text}: " if s.verdict is not None else ""
    line += f"best patch {b.patch_id} sigma {b.sigma_mm:.3f} mm (margin {b.margin or 0:.1%})"
    if w:
        line += f"; best polyp {w.polyp_id} (patch {w.patch_id}, rank {w.rank_among_all})"
    return line


def correct_patch(polyp_ids: np.ndarray, target_polyp_id: int | None) -> int | None:
    """The patch of the polyp the OC view looks at; None when that is not known."""
    if target_polyp_id is None:
        return None
    hit = np.flatnonzero(np.asarray(polyp_ids) == target_polyp_id)
    return int(hit[0]) if len(hit) else None


def target_polyp(truth_json: str | Path | None) -> int | None:
    """The polyp the OC view looks at: ``target_polyp_id`` of a phantom's truth.json (None:
    no truth file, or no target in it)."""
    from colonmatch.ctc.annotations import read_annotations

    if truth_json is None or not Path(truth_json).is_file():
        return None
    return read_annotations(truth_json).target_polyp_id


@dataclasses.dataclass(frozen=True)
class PaperFigures:
    """The paper's yardsticks for one method (Roth et al. 2014, Table 1 and Sec. 3.4)."""

    method: str
    best_patch: int
    best_label: str
    correct_patch: int | None
    correct_rank: int | None
    sigma_correct_mm: float | None
    polyp_sigma_mm: dict[int, float]            # polyp id → σ at its patch
    polyp_ratio: dict[int, float | None]        # polyp id → σ / σ at the correct polyp (None: unknown)
    ratio_other_polyp: float | None  # min over wrong polyps of σ / σ_correct


def paper_figures(table: ScoreTable, target_polyp_id: int | None) -> tuple[PaperFigures, ...]:
    """Table 1 of the paper for every method of ``table``."""
    ids = np.asarray(table.polyp_ids)
    polyp_patches = {int(ids[i]): int(i) for i in np.flatnonzero(ids >= 0)}
    cp = correct_patch(ids, target_polyp_id)
    out = []
    for m in table.methods:
        sig, rank = m.sigma, m.rank
        ps = {pid: float(sig[i]) for pid, i in polyp_patches.items()}
        ratio = {pid: (s / sig[cp] if cp is not None else None) for pid, s in ps.items()}
        others = [r for pid, r in ratio.items() if pid != target_polyp_id and r is not None]
        out.append(PaperFigures(
            method=m.name, best_patch=m.best, best_label=str(table.labels[m.best]),
            correct_patch=cp, correct_rank=int(rank[cp]) if cp is not None else None,
            sigma_correct_mm=float(sig[cp]) if cp is not None else None,
            polyp_sigma_mm=ps, polyp_ratio=ratio,
            ratio_other_polyp=min(others) if others else None))
    return tuple(out)

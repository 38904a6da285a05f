"""Scoring every CTC patch against one OC cloud: σ table, ranks, confidence, its files."""

from colonmatch.scoring.answers import (
    Answer,
    MethodSummary,
    PaperFigures,
    correct_patch,
    paper_figures,
    summarise,
    target_polyp,
)
from colonmatch.scoring.score import DEFAULT_METHODS, score, score_to_dir
from colonmatch.scoring.store import (
    MethodScores,
    RunRecord,
    ScoreTable,
    load_paper_figures,
    load_run_record,
    load_score_dir,
    load_summary,
    rank_of,
    write_paper_figures,
    write_run_record,
    write_score_dir,
)

__all__ = ["DEFAULT_METHODS", "Answer", "MethodScores", "MethodSummary", "PaperFigures",
           "RunRecord", "ScoreTable", "correct_patch", "load_paper_figures", "load_run_record",
           "load_score_dir", "load_summary", "paper_figures", "rank_of", "score", "score_to_dir",
           "summarise", "target_polyp", "write_paper_figures", "write_run_record",
           "write_score_dir"]

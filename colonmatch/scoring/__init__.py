"""Scoring every CTC patch against one OC cloud: σ table, ranks, confidence, its files."""

from colonmatch.scoring.answers import (
    Answer,
    MethodSummary,
    PaperFigures,
    correct_patch,
    paper_figures,
    summarise,
    summarise_table,
    target_polyp,
)
from colonmatch.scoring.score import DEFAULT_METHODS, score, score_to_dir
from colonmatch.scoring.store import (
    ScoreSummary,
    load_score_dir,
    load_score_settings,
    load_summary,
    write_score_dir,
)
from colonmatch.scoring.table import MethodScores, ScoreTable, rank_of

__all__ = ["DEFAULT_METHODS", "Answer", "MethodScores", "MethodSummary", "PaperFigures",
           "ScoreSummary", "ScoreTable", "correct_patch", "load_score_dir", "load_score_settings",
           "load_summary", "paper_figures", "rank_of", "score", "score_to_dir", "summarise",
           "summarise_table", "target_polyp", "write_score_dir"]

"""Scoring every CTC patch against one OC cloud: sigma table, ranks, confidence."""

from colonmatch.scoring.score import DEFAULT_METHODS, ScoreTable, score, score_to_dir

__all__ = ["DEFAULT_METHODS", "ScoreTable", "score", "score_to_dir"]

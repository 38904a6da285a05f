"""The whole pipeline on a case folder, and its report (issue 7)."""

from colonmatch.run.case import Case, find_case
from colonmatch.run.pipeline import RUN_METHODS, RunResult, RunSettings, run_case

__all__ = ["RUN_METHODS", "Case", "RunResult", "RunSettings", "find_case", "run_case"]

"""The whole pipeline on a case folder, its report, and the case and result folders."""

from colonmatch.run.case import Case, find_case
from colonmatch.run.folders import CaseFolder, Readable, ResultFolder
from colonmatch.run.pipeline import RunResult, run_case
from colonmatch.run.record import (
    RunInputs,
    RunRecord,
    load_paper_figures,
    load_run_record,
    write_paper_figures,
    write_run_record,
)
from colonmatch.run.settings import RUN_METHODS, RunSettings

__all__ = ["RUN_METHODS", "Case", "CaseFolder", "Readable", "ResultFolder", "RunInputs",
           "RunRecord", "RunResult", "RunSettings", "find_case", "load_paper_figures",
           "load_run_record", "run_case", "write_paper_figures", "write_run_record"]

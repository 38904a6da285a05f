"""Registration of an OC cloud to CTC patches: rigid CPD (the paper), pycpd, ICP, our matcher."""

from colonmatch.registration.cpd import CPDSettings, cpd_rigid
from colonmatch.registration.methods import METHOD_NAMES, get_method
from colonmatch.registration.problem import Problem
from colonmatch.registration.result import RegistrationResult
from colonmatch.registration.settings import ScoreSettings, resolve_score_settings

__all__ = ["CPDSettings", "METHOD_NAMES", "Problem", "RegistrationResult", "ScoreSettings",
           "cpd_rigid", "get_method", "resolve_score_settings"]

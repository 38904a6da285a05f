"""Registration of an OC cloud to CTC patches: rigid CPD (the paper), pycpd, ICP, our matcher."""

from colonmatch.registration.cpd import CPDSettings, cpd_rigid
from colonmatch.registration.methods import METHOD_NAMES, Settings, get_method
from colonmatch.registration.result import RegistrationResult

__all__ = ["CPDSettings", "METHOD_NAMES", "RegistrationResult", "Settings", "cpd_rigid",
           "get_method"]

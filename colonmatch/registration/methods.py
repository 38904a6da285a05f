"""Registration methods by name: each scores one OC cloud against every CTC patch.

``get_method(name)`` is the factory. Every method takes the same :class:`Problem` (the
cloud, the patches, the dense surface, the shared multi-start and coarse stage) and returns
one :class:`RegistrationResult` per patch, in patch order.
"""

from __future__ import annotations

from typing import Protocol

from colonmatch.errors import InputError
from colonmatch.registration.cpd_method import CPDMethod, PycpdMethod
from colonmatch.registration.icp_method import ICPMethod
from colonmatch.registration.matcher_method import MatcherMethod
from colonmatch.registration.problem import Problem
from colonmatch.registration.result import RegistrationResult

__all__ = ["METHOD_NAMES", "Method", "Problem", "get_method"]


class Method(Protocol):
    name: str

    def run(self, problem: Problem) -> list[RegistrationResult]: ...


_METHODS = {
    "matcher": MatcherMethod,
    "cpd": CPDMethod,
    "pycpd": PycpdMethod,
    "icp-point": lambda: ICPMethod("icp-point", "point"),
    "icp-plane": lambda: ICPMethod("icp-plane", "plane"),
    "gicp": lambda: ICPMethod("gicp", "gicp"),
}
METHOD_NAMES = tuple(_METHODS)


def get_method(name: str) -> Method:
    """The method called ``name``; an unknown name is an InputError listing the valid ones."""
    if name not in _METHODS:
        raise InputError("--method", f"unknown method {name!r}; valid: {', '.join(METHOD_NAMES)}")
    return _METHODS[name]()

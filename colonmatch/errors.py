"""One exception type for bad input, so the CLI can print one clear line and exit non-zero."""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Bad user input: names the offending input and what is wrong with it."""

    def __init__(self, source: str | Path | None, problem: str):
        self.source = None if source is None else str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}" if self.source else problem)

"""How an output names an input path: the one rule for every record, report and log.

Input paths in hospitals often hold a patient's name (``/data/Doe^Jane_19700101/case``), and
result folders are shared. So an output names an input by the shortest path from the folder
it is written into that names no folder but the input itself:

- a path inside that folder, relative to it (``frames``, ``ct.nii.gz``);
- a path beside one of its ancestors, as ``..`` steps and the input's name (``../case``:
  the demo's case beside its result; ``..``: the case holding its result);
- anything else by its name alone (``case``, ``video.mp4``): found again only where the
  reader is told where to look.

Absolute paths only when the user asks (``--record-paths``). :func:`resolve_recorded` reads
any of them back against the folder they were written into.
"""

from __future__ import annotations

import os
from pathlib import Path


def recorded_path(path: str | Path, relative_to: str | Path, *, absolute: bool = False) -> str:
    """``path`` as an output written into the folder ``relative_to`` names it (module rule).

    Both are compared resolved (symbolic links followed), so the ``..`` steps hold on disk.
    """
    p = Path(path).resolve()
    if absolute:
        return str(p)
    try:
        rel = Path(os.path.relpath(p, Path(relative_to).resolve()))
    except ValueError:          # another drive: no relative path exists
        return p.name
    down = [part for part in rel.parts if part != os.pardir]
    climbs = len(rel.parts) > len(down)
    if not climbs or len(down) <= 1:
        return rel.as_posix()
    return p.name


def resolve_recorded(recorded: str | Path, folder: str | Path) -> Path:
    """A path :func:`recorded_path` wrote into ``folder``, as a path to open (an absolute one
    stays as it is; a bare name resolves inside ``folder``, where it may not exist)."""
    return (Path(folder) / recorded).resolve()

"""`rescore_result`: score a finished run's OC view again with some methods, in place.

A researcher who changes a method (or its settings) wants the batch table again without
redoing the CTC and the reconstruction, which do not depend on it. The run's own
``crop/cloud.ply`` and ``ctc/`` are scored again with those methods, with the scoring settings
``run.json`` records (or those given) at the scale rule the run used (its ``metric``), and
their rows, transforms, summary and paper figures replace the old ones. The score folder is
replaced atomically, then the paper figures, then run.json, which records what was rescored
with which settings, so that a rerun skips what is current. The report pages (Markdown, HTML,
PNG) keep the first run's figures: run the case again for those.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path

from colonmatch.registration.settings import resolve_score_settings
from colonmatch.run.settings import RunSettings


def method_fingerprint(settings: RunSettings, method: str, metric: bool) -> str:
    """What a rescore of ``method`` depends on: the scoring settings as run (JSON)."""
    from colonmatch.settings import to_dict

    score = resolve_score_settings(settings.score, metric=metric)
    score = dataclasses.replace(score, progress=False, workers=1)   # how, not what
    return json.dumps({"method": method, "score": to_dict(score)}, sort_keys=True)


def rescore_result(result_dir: str | Path, methods: Sequence[str], *,
                   settings: RunSettings | None = None,
                   case_dir: str | Path | None = None) -> list[str]:
    """Rescore ``methods`` in the finished run folder ``result_dir``; returns those redone
    (a method whose recorded fingerprint equals the current one is skipped).

    Args:
        settings: whose ``score`` settings to rescore with; None: those ``run.json`` records
            (:attr:`RunRecord.settings`), the ones the run was scored with.
        case_dir: the run's case folder, for its truth.json (the target polyp); default the
            one run.json names (:meth:`RunRecord.path`).
    """
    from colonmatch.errors import InputError
    from colonmatch.io.atomic import atomic_dir
    from colonmatch.run.folders import ResultFolder
    from colonmatch.run.record import write_paper_figures, write_run_record
    from colonmatch.scoring import load_score_dir, paper_figures, target_polyp, write_score_dir
    from colonmatch.scoring.exports import write_exports
    from colonmatch.scoring.score import score_files

    folder = ResultFolder.open(result_dir)
    res, run = folder.root, folder.run_record()
    if folder.crop is None or not (folder.crop / "cloud.ply").is_file():
        raise InputError(res, "no crop/cloud.ply: not a finished run (run the case again)")
    cloud, cameras = folder.crop / "cloud.ply", folder.recon and folder.recon / "poses.txt"
    settings = run.settings if settings is None else settings
    todo = [m for m in methods
            if run.rescored.get(m) != method_fingerprint(settings, m, run.metric)]
    if not todo:
        return []
    truth = folder.input_path("truth", case_dir=case_dir)
    if truth is not None and not truth.is_file():
        # Without it the paper's figures would lose the correct polyp: say so, change nothing.
        raise InputError(res / "run.json", f"the case's truth ({run.inputs.truth} in case "
                         f"{run.case}) is not found from here; pass the case folder, or run "
                         "the case with --record-paths")
    before = load_score_dir(folder.score)
    new = score_files(cloud, folder.ctc, methods=todo,
                      cameras=cameras if cameras and cameras.is_file() else None,
                      settings=dataclasses.replace(
                          resolve_score_settings(settings.score, metric=run.metric),
                          progress=False))
    table = before.replaced(new)
    with atomic_dir(folder.score, overwrite=True, inputs=(cloud, folder.ctc), command="score") as tmp:
        write_score_dir(tmp, table)
        write_exports(tmp, table, cloud_path=cloud, ctc_dir=folder.ctc)
    write_paper_figures(res, paper_figures(table, target_polyp(truth)))
    timings = {**run.timings_s, **{f"score:{m.name}": m.time_s for m in new.methods}}
    rescored = {**run.rescored, **{m: method_fingerprint(settings, m, run.metric) for m in todo}}
    write_run_record(res, dataclasses.replace(run, timings_s=timings, rescored=rescored))
    return todo

"""`rescore_result`: score a finished run's OC view again with some methods, in place.

A researcher who changes a method (or its settings) wants the batch table again without
redoing the CTC and the reconstruction, which do not depend on it. The run's own
``recon/cloud_roi.ply`` and ``ctc/`` are scored again with those methods, at the scale rule
the run used (fixed for given poses, free for tracked ones), and their rows, transforms,
summary and paper figures replace the old ones. Each file is replaced atomically; run.json
records what was rescored with which settings, so a rerun skips what is current. The report
pages (Markdown, HTML, PNG) keep the first run's figures: run the case again for those.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.atomic import atomic_path
from colonmatch.registration.settings import resolve_score_settings
from colonmatch.run.pipeline import RunSettings


def method_fingerprint(settings: RunSettings, method: str, metric: bool) -> str:
    """What a rescore of ``method`` depends on: the scoring settings as run (JSON)."""
    score = resolve_score_settings(settings.score, metric=metric)
    score = dataclasses.replace(score, progress=False, workers=1)   # how, not what
    return json.dumps({"method": method, "score": dataclasses.asdict(score)}, sort_keys=True,
                      default=str)


def is_metric(run: dict, settings: RunSettings) -> bool:
    """The run's scale rule: given poses are metric unless the settings say otherwise."""
    if settings.metric_scale != "auto":
        return settings.metric_scale == "yes"
    return run["inputs"].get("poses") is not None


def rescore_result(result_dir: str | Path, methods: Sequence[str], *,
                   settings: RunSettings = RunSettings()) -> list[str]:
    """Rescore ``methods`` in the finished run folder ``result_dir``; returns those redone
    (a method whose recorded fingerprint equals the current one is skipped)."""
    import open3d as o3d

    from colonmatch.ctc import load_patches
    from colonmatch.run.report import paper_figures
    from colonmatch.scoring import score
    from colonmatch.scoring.score import validate_cloud

    res = Path(result_dir)
    run_path = res / "run.json"
    if not run_path.is_file():
        raise InputError(res, "no run.json: not a finished run folder")
    run = json.loads(run_path.read_text())
    metric = is_metric(run, settings)
    done = run.get("rescored", {})
    todo = [m for m in methods if done.get(m) != method_fingerprint(settings, m, metric)]
    if not todo:
        return []
    patches = load_patches(res / "ctc")
    mesh = o3d.io.read_triangle_mesh(str(res / "ctc" / "colon.ply"))
    P, nrm = validate_cloud(o3d.io.read_point_cloud(str(res / "recon" / "cloud_roi.ply")),
                            source=str(res / "recon" / "cloud_roi.ply"))
    score_settings = resolve_score_settings(settings.score, metric=metric)
    table = score(P, patches, methods=todo, surface=mesh, normals=nrm,
                  settings=dataclasses.replace(score_settings, progress=False))

    # scores.csv: the other methods' rows kept, these methods' rows replaced.
    with open(res / "score" / "scores.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["method"] not in todo]
    rows += table.rows()
    with atomic_path(res / "score" / "scores.csv") as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    with np.load(res / "score" / "transforms.npz") as z:
        transforms = {k: z[k] for k in z.files}
    transforms.update({m.method: m.T_ct_oc for m in table.methods})
    with atomic_path(res / "score" / "transforms.npz") as tmp:
        np.savez_compressed(tmp, **transforms)
    summary = json.loads((res / "score" / "summary.json").read_text())
    summary["methods"].update(table.summary())
    _write_json(res / "score" / "summary.json", summary)

    truth = run["inputs"].get("truth")
    correct = json.loads(Path(truth).read_text()).get("target_polyp_id") if truth and Path(
        truth).is_file() else None
    ids = np.asarray(patches.polyp_ids)
    polyp_patches = {int(ids[i]): int(i) for i in np.flatnonzero(ids >= 0)}
    new = {f.method: dataclasses.asdict(f) for f in paper_figures(table, polyp_patches, correct)}
    figs = [new.pop(f["method"], f) for f in json.loads((res / "paper_figures.json").read_text())]
    _write_json(res / "paper_figures.json", figs + list(new.values()))

    for m in table.methods:
        run["timings_s"][f"score:{m.method}"] = m.time_s
        done[m.method] = method_fingerprint(settings, m.method, metric)
    run["rescored"] = done
    _write_json(run_path, run)
    return todo


def _write_json(path: Path, obj) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2) + "\n")

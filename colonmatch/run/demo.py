"""`run_demo`: the main job end to end on a generated `paper` phantom (`colonmatch demo`).

The phantom goes to ``out/case`` and the result to ``out/result``, each written atomically
under its final name by its own stage, so every path a result file names is the final one.
"""

from __future__ import annotations

from pathlib import Path

from colonmatch.run.pipeline import RunResult, run_case
from colonmatch.run.settings import RunSettings


def run_demo(out: str | Path = "demo_out", *, seed: int = 0, poses: str = "track",
             phantom: dict | None = None, overwrite: bool = False, record_paths: bool = False,
             workers: int | None = None, echo=print) -> RunResult:
    """Make the `paper` phantom in ``out/case`` and run the pipeline on it into ``out/result``.

    Args:
        poses: ``track`` (from the video, free scale: the paper's setting), ``gt`` (the
            phantom's true poses, metric: an oracle) or ``auto``.
        workers: threads for the plane sweep and the scoring (None: the machine's cores);
            the results do not depend on it.
        phantom: overrides of the phantom's settings (e.g. ``width``, ``height``,
            ``n_frames``); default the paper's 1920×540, 48 frames.
        overwrite: replace ``out/case`` and ``out/result``; anything else in ``out`` is kept.
        record_paths: the result names the case by absolute paths, not as ``../case``
            (`run_case`).
    """
    from colonmatch.io.atomic import check_output
    from colonmatch.phantom import make_phantom

    out = Path(out)
    for folder in (out / "case", out / "result"):   # both, before the phantom is made
        check_output(folder, overwrite=overwrite)
    echo("[0/5] phantom (paper preset)")
    ph = make_phantom(out / "case", seed=seed, preset="paper", overwrite=overwrite,
                      **(phantom or {}))
    echo(f"      {ph.size_bytes / 1e6:.0f} MB, {ph.time_s:.1f} s")
    return run_case(out / "case", out / "result", settings=RunSettings(poses=poses).with_workers(workers),
                    overwrite=overwrite, record_paths=record_paths, echo=echo)

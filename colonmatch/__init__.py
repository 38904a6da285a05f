"""colonmatch: match polyps seen in optical colonoscopy to CT colonography (Roth et al. 2014).

Every command has a Python twin here, imported lazily so that ``import colonmatch`` stays light:

- :func:`extract_ctc` (``colonmatch ctc``): CT → wall mesh and labelled patches.
- :func:`reconstruct` (``colonmatch reconstruct``): OC frames → fused point cloud.
- :func:`crop_to_dir` (``colonmatch crop``): the fused cloud → the OC view around the polyp.
- :func:`score` / :func:`score_to_dir` (``colonmatch score``): σ of every patch and method.
- :func:`run_case` (``colonmatch run``), :func:`run_demo` (``colonmatch demo``),
  :func:`run_batch` (``colonmatch batch``).
- Records that load back: :func:`load_score_dir`, :func:`load_summary` (a score folder),
  :func:`load_run_record` (``run.json``: ``run_case(case, out,
  settings=load_run_record(old).settings)`` reruns a result), :func:`load_ctc_record`
  (``ctc.json``).
- :func:`calibrate` (``colonmatch calibrate``): checkerboard images or video → intrinsics.
- :func:`write_exports`: σ on the colon (.vtp), the registered OC cloud, ITK .tfm, Slicer
  markups of the candidates (``colonmatch score`` writes them in ``score/slicer/``).
- Inputs: :func:`load_patches`, :func:`read_ct` and :func:`list_series` (DICOM series),
  :func:`read_tum`, :class:`PoseSource` and :func:`poses_for_frames` (a tracker's or COLMAP's
  poses at the frame times), :func:`read_intrinsics` (JSON or OpenCV YAML/XML),
  :func:`read_markups` / :func:`write_markups` (3D Slicer), :func:`iter_raw_frames`
  (a video, streamed).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "extract_ctc": "colonmatch.ctc", "load_patches": "colonmatch.ctc", "CTCSettings": "colonmatch.ctc",
    "reconstruct": "colonmatch.recon", "ReconSettings": "colonmatch.recon",
    "crop_to_dir": "colonmatch.recon.crop", "crop_view": "colonmatch.recon.crop",
    "CropSettings": "colonmatch.recon.crop",
    "score": "colonmatch.scoring", "score_to_dir": "colonmatch.scoring",
    "load_score_dir": "colonmatch.scoring", "load_summary": "colonmatch.scoring",
    "load_run_record": "colonmatch.run.record", "load_ctc_record": "colonmatch.ctc",
    "ScoreSettings": "colonmatch.registration.settings",
    "resolve_score_settings": "colonmatch.registration.settings",
    "run_case": "colonmatch.run", "RunSettings": "colonmatch.run", "run_demo": "colonmatch.run.demo",
    "run_batch": "colonmatch.run.batch",
    "read_ct": "colonmatch.io.ct", "read_tum": "colonmatch.io", "write_tum": "colonmatch.io",
    "read_intrinsics": "colonmatch.io", "Intrinsics": "colonmatch.io", "InputError": "colonmatch.errors",
    "calibrate": "colonmatch.calib", "write_exports": "colonmatch.scoring.exports",
    "list_series": "colonmatch.io.dicom", "PoseSource": "colonmatch.io.poses",
    "poses_for_frames": "colonmatch.io.poses", "read_markups": "colonmatch.io.markups",
    "write_markups": "colonmatch.io.markups", "iter_raw_frames": "colonmatch.io.video",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'colonmatch' has no attribute {name!r}")

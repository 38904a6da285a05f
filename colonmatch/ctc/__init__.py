"""CT colonography stage: from a CT volume to labelled surface patches (docs/design.md).

``extract_ctc(ct, out_dir)`` segments the air-distended colon, meshes its wall at the
half-way HU level in CT physical mm (LPS), spreads ``n_patches`` centres evenly over it (one
at each annotated polyp) and cuts geodesic patches of even point density around them.
``load_patches(dir)`` reads them back for the scoring stage, ``load_ctc_record(dir)`` the
folder's record (``ctc.json``: settings, CT grid, lumen, mesh, polyps).
"""

from colonmatch.ctc.annotations import (
    Annotations,
    FoldAnnotation,
    PolypAnnotation,
    read_annotations,
)
from colonmatch.ctc.pipeline import CTCResult, extract_ctc
from colonmatch.ctc.record import CTCRecord, PolypPatch, load_ctc_record, write_ctc_record
from colonmatch.ctc.settings import CTCSettings
from colonmatch.ctc.store import PatchSet, load_patches, write_patches

__all__ = [
    "Annotations",
    "CTCRecord",
    "CTCResult",
    "CTCSettings",
    "FoldAnnotation",
    "PatchSet",
    "PolypAnnotation",
    "PolypPatch",
    "extract_ctc",
    "load_ctc_record",
    "load_patches",
    "read_annotations",
    "write_ctc_record",
    "write_patches",
]

"""CT colonography stage: from a CT volume to labelled surface patches (DESIGN.md, issue 3).

``extract_ctc(ct, out_dir)`` segments the air-distended colon, meshes its wall at the
half-way HU level in CT physical mm (LPS), spreads ``n_patches`` centres evenly over it (one
at each annotated polyp) and cuts geodesic patches of even point density around them.
``load_patches(dir)`` reads them back for the scoring stage.
"""

from colonmatch.ctc.annotations import (
    Annotations,
    FoldAnnotation,
    PolypAnnotation,
    read_annotations,
)
from colonmatch.ctc.pipeline import CTCResult, PolypPatch, extract_ctc
from colonmatch.ctc.settings import CTCSettings
from colonmatch.ctc.store import PatchSet, load_patches, write_patches

__all__ = [
    "Annotations",
    "CTCResult",
    "CTCSettings",
    "FoldAnnotation",
    "PatchSet",
    "PolypAnnotation",
    "PolypPatch",
    "extract_ctc",
    "load_patches",
    "read_annotations",
    "write_patches",
]

"""CT colonography stage: segment the colon, mesh its wall, cut labelled surface patches.

    python examples/02_ctc_patches.py CASE_DIR OUT_DIR

CASE_DIR is what `colonmatch phantom` wrote (any CT works: a DICOM folder or a NIfTI file,
with polyps as a CSV, a Slicer markups file or a phantom's truth.json). Writes OUT_DIR/ctc, as
`colonmatch ctc CASE_DIR/ct.nii.gz --out OUT_DIR/ctc --annotations CASE_DIR/truth.json` does.
"""

from __future__ import annotations

import sys
from pathlib import Path

import colonmatch


def main(case: Path, out: Path) -> None:
    settings = colonmatch.CTCSettings(n_patches=120)          # the paper used 370
    ctc = colonmatch.extract_ctc(case / "ct.nii.gz", out / "ctc", settings=settings,
                                 annotations=case / "truth.json")
    patches = ctc.patches
    print(f"lumen {ctc.lumen_volume_ml:.0f} ml, {len(patches)} patches of radius "
          f"{patches.radius_mm:g} mm")
    for label in ("polyp", "fold", "wall"):
        print(f"  {label:5s} {int((patches.labels == label).sum())}")
    for p in ctc.polyps:
        print(f"polyp {p.polyp_id} -> patch {p.patch_id}, centre {patches.centers_mm[p.patch_id]}")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))

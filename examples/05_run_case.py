"""The whole pipeline on one case folder, and the answer it gives.

    python examples/05_run_case.py CASE_DIR OUT_DIR [--poses track|gt|auto]

Runs CTC patches, OC reconstruction, crop, scoring and the report into OUT_DIR (as
`colonmatch run CASE_DIR --out OUT_DIR` does), then prints each method's verdict: the
reported polyp in view (or none) and its calibrated confidence.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import colonmatch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--poses", default="auto")
    a = ap.parse_args()
    settings = colonmatch.RunSettings(poses=a.poses, methods=("matcher", "cpd"))
    result = colonmatch.run_case(a.case, a.out, settings=settings, overwrite=True)
    for method, summary in result.summary.items():
        v = summary.verdict
        print(f"{method:8s} {v.text}; best patch {v.patch_id}, runner-up {v.rival_patch_id}")
    print(f"report: {result.report_md}")


if __name__ == "__main__":
    main()

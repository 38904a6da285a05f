"""Scoring stage: crop the OC view, register it to every CTC patch, compare CPD with ICP.

    python examples/04_score_cpd_vs_icp.py OUT_DIR

OUT_DIR holds `ctc/` and `recon/` from examples 02 and 03. Crops the fused cloud to the view
around the fixated polyp (as `colonmatch crop` does), scores it in memory with the paper's
rigid CPD and the point-to-point ICP baseline (as `colonmatch score` does), and prints each
method's best patch, the σ there, and where the reported polyps rank.
"""

from __future__ import annotations

import sys
from pathlib import Path

import colonmatch
from colonmatch.io import read_tum


def main(out: Path) -> None:
    patches = colonmatch.load_patches(out / "ctc")
    view = colonmatch.crop_to_dir(out / "recon", out / "crop", radius=patches.radius_mm)
    _, T_world_cam = read_tum(out / "recon" / "poses.txt")
    settings = colonmatch.resolve_score_settings(colonmatch.ScoreSettings(), metric=True)
    table = colonmatch.score(view.cloud, patches, methods=["cpd", "icp-point"],
                             cameras=T_world_cam[:, :3, 3], settings=settings)
    polyps = [i for i, label in enumerate(patches.labels) if label == "polyp"]
    for m in table.methods:
        best = m.best
        ranks = ", ".join(f"polyp {patches.polyp_ids[i]} rank {m.rank[i]}" for i in polyps)
        print(f"{m.name:10s} best patch {best} ({patches.labels[best]}), σ {m.sigma[best]:.3f} mm;"
              f" {ranks}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))

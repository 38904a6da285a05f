"""OC reconstruction stage: frames and camera poses -> depth maps -> one fused point cloud.

    python examples/03_reconstruct.py CASE_DIR OUT_DIR

Uses the phantom's ground-truth poses (as an EM tracker would give them, in mm); leave
``poses`` out to track the camera from the video instead. Writes OUT_DIR/recon, as
`colonmatch reconstruct CASE_DIR/video.mp4 --intrinsics CASE_DIR/intrinsics.json
--poses CASE_DIR/trajectory_gt.txt --out OUT_DIR/recon` does, and prints the median distance
of the cloud to the true wall (the phantom's STL).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import open3d as o3d

import colonmatch


def main(case: Path, out: Path) -> None:
    rec = colonmatch.reconstruct(case / "video.mp4", case / "intrinsics.json", out / "recon",
                                 poses=case / "trajectory_gt.txt")
    points_ct = np.asarray(rec.cloud.points)               # given poses: CT mm
    wall = o3d.t.geometry.RaycastingScene()
    wall.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(
        o3d.io.read_triangle_mesh(str(case / "phantom.stl"))))
    error_mm = wall.compute_distance(o3d.core.Tensor(points_ct.astype(np.float32))).numpy()
    print(f"{len(points_ct)} points from {len(rec.depth)} depth maps, depth range "
          f"{rec.depth_range[0]:.1f}-{rec.depth_range[1]:.1f} mm")
    print(f"distance to the true wall: median {np.median(error_mm):.2f} mm, "
          f"90th percentile {np.percentile(error_mm, 90):.2f} mm")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))

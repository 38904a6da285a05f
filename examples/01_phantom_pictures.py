"""Look at a phantom: a contact sheet of its video frames and the colon mesh with polyps marked.

    python examples/01_phantom_pictures.py CASE_DIR [--out docs/img]

CASE_DIR is what `colonmatch phantom` wrote. Writes `contact_sheet.png` and `phantom_mesh.png`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import imageio_ffmpeg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402


def contact_sheet(case: Path, out: Path, n: int = 6) -> Path:
    reader = imageio_ffmpeg.read_frames(str(case / "video.mp4"))
    w, h = next(reader)["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader]
    pick = np.linspace(0, len(frames) - 1, n).round().astype(int)
    fig, axes = plt.subplots(n // 2, 2, figsize=(16, 16 * h / w * n / 4 + 0.6))
    for ax, k in zip(axes.ravel(), pick, strict=True):
        ax.imshow(frames[k])
        ax.set_title(f"frame {k}", fontsize=9)
        ax.axis("off")
    fig.suptitle(f"{case.name}: virtual colonoscope sweep ({w}×{h}, interlaced fields)")
    fig.tight_layout()
    path = out / "contact_sheet.png"
    fig.savefig(path, dpi=60)
    plt.close(fig)
    return path


def mesh_picture(case: Path, out: Path) -> Path:
    truth = json.loads((case / "truth.json").read_text())
    mesh = o3d.io.read_triangle_mesh(str(case / "phantom.stl"))
    v = np.asarray(mesh.vertices)
    tri = np.asarray(mesh.triangles)
    mesh.compute_vertex_normals()
    shade = 0.35 + 0.65 * np.abs(np.asarray(mesh.vertex_normals) @ np.array([0.3, -0.4, 0.86]))
    keep = v[tri].mean(1)[:, 1] > np.median(v[:, 1])          # cut away the anterior half
    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot_trisurf(v[:, 0], v[:, 1], v[:, 2], triangles=tri[keep][::3], color="#d9a49b",
                    linewidth=0, antialiased=False, shade=True, alpha=0.9)
    del shade
    for p in truth["polyps"]:
        a = np.array(p["apex"])
        ax.scatter(*a, s=80, c="tab:blue", depthshade=False)
        ax.text(*(a + 6 * np.array(p["normal"])), f"{p['diameter_mm']:g} mm", color="tab:blue")
    _, T = _tum(case / "trajectory_gt.txt")
    ax.plot(T[:, 0, 3], T[:, 1, 3], T[:, 2, 3], "m.", ms=3, label="scope tip (ground truth)")
    ax.set_box_aspect(np.ptp(v, axis=0))
    ax.set_xlabel("x (mm, LPS)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.view_init(elev=60, azim=-90)
    ax.legend(loc="upper left")
    ax.set_title(f"{case.name}: phantom wall (posterior half), polyps and sweep")
    path = out / "phantom_mesh.png"
    fig.savefig(path, dpi=70, bbox_inches="tight")
    plt.close(fig)
    return path


def _tum(path):
    from colonmatch.io.trajectory import read_tum

    return read_tum(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", type=Path)
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for p in (contact_sheet(args.case, args.out), mesh_picture(args.case, args.out)):
        print(p)


if __name__ == "__main__":
    main()

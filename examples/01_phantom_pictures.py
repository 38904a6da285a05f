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
    """Ray-cast the wall cut open along the colon, once from each side, polyps marked."""
    from colonmatch.transforms import look_at

    truth = json.loads((case / "truth.json").read_text(encoding="utf-8"))
    mesh = o3d.io.read_triangle_mesh(str(case / "phantom.stl"))
    v, tri = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    centre_line = np.asarray(truth["centerline_mm"])
    mid = v.mean(0)
    axis = centre_line[-1] - centre_line[0]
    axis /= np.linalg.norm(axis)
    _, T_sweep = _tum(case / "trajectory_gt.txt")
    fig, axes = plt.subplots(2, 1, figsize=(12, 7.5))
    for ax, side in zip(axes, (np.array([0.0, 1.0, 0.0]), np.array([0.0, -1.0, 0.0])), strict=True):
        view = side - np.dot(side, axis) * axis
        view /= np.linalg.norm(view)
        # Keep the half of the wall away from the eye, so we look into the opened lumen.
        cl_idx = np.clip(np.round((v[tri].mean(1) - centre_line[0]) @ axis).astype(int), 0, len(centre_line) - 1)
        far = ((v[tri].mean(1) - centre_line[cl_idx]) @ view) > 0
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(tri[far].astype(np.uint32)))
        W, H, f = 1300, 440, 2500.0
        eye = mid - 600.0 * view
        T = look_at(eye, mid, np.array([0.0, 0.0, 1.0]))
        uu, vv = np.meshgrid(np.arange(W), np.arange(H))
        d = np.stack([(uu - W / 2) / f, (vv - H / 2) / f, np.ones_like(uu, float)], -1).reshape(-1, 3) @ T[:3, :3].T
        ans = scene.cast_rays(o3d.core.Tensor(np.concatenate([np.broadcast_to(eye, d.shape), d], 1).astype(np.float32)))
        t = ans["t_hit"].numpy()
        n = ans["primitive_normals"].numpy()
        lam = np.abs((n * (d / np.linalg.norm(d, axis=1, keepdims=True))).sum(1))
        img = np.ones((H * W, 3))
        hit = np.isfinite(t)
        img[hit] = (0.25 + 0.75 * lam[hit, None]) * np.array([0.85, 0.55, 0.5])
        ax.imshow(img.reshape(H, W, 3))
        Tcw = np.linalg.inv(T)

        def project(p, Tcw=Tcw, f=f, W=W, H=H):
            pc = p @ Tcw[:3, :3].T + Tcw[:3, 3]
            return f * pc[..., 0] / pc[..., 2] + W / 2, f * pc[..., 1] / pc[..., 2] + H / 2

        for p in truth["polyps"]:
            if np.dot(np.array(p["normal"]), view) < 0:   # on the far half, facing the eye
                x, y = project(np.array(p["apex"]))
                ax.plot(x, y, "o", ms=16, mfc="none", mec="tab:blue", mew=2)
                ax.annotate(f"{p['diameter_mm']:g} mm polyp", (x, y), (x + 25, y - 25), color="tab:blue",
                            fontsize=11, fontweight="bold")
        x, y = project(T_sweep[:, :3, 3])
        ax.plot(x, y, ".", color="m", ms=3)
        ax.set_title("viewed from " + ("posterior" if side[1] > 0 else "anterior") + " (near half cut away);"
                     " magenta: scope tip path", fontsize=10)
        ax.axis("off")
    fig.suptitle(f"{case.name}: the phantom's wall ({truth['length_mm']:.0f} mm), "
                 f"{len(truth['folds'])} fold crescents, {len(truth['polyps'])} polyps")
    fig.tight_layout()
    path = out / "phantom_mesh.png"
    fig.savefig(path, dpi=70)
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

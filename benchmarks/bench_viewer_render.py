"""Server-side virtual endoscopy (viewer/endoscopy.py): render time per frame at two sizes.

Renders the CTC colon from the registered camera of the sweep's middle frame (the best
patch of the first method) at 480×135 and 960×270, and, in the same process on the same rays,
Open3D's bare ``RaycastingScene.cast_rays``: the floor of any ray-cast renderer. Timings on a
shared machine are noisy, so the two are interleaved and their ratio is the figure to
compare; the absolute milliseconds are for this run only.

    python benchmarks/bench_viewer_render.py [RESULT_DIR] [--repeats 15]

Without RESULT_DIR a synthetic result folder (tests/fixtures/synthetic/result_dir.py: a 200k
vertex tube) is made in a temporary folder.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SIZES = ((480, 135), (960, 270))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result", nargs="?", type=Path, help="a result folder (colonmatch run)")
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.result
        if root is None:
            from tests.fixtures.synthetic.result_dir import make_result_dir

            root = make_result_dir(Path(tmp) / "result", n_theta=400, n_len=500).root
        run(root, args.repeats)


def run(root: Path, repeats: int) -> None:
    from colonmatch.ctc.mesh import ColonMesh
    from colonmatch.transforms import registered_camera
    from colonmatch.viewer.data import load_result
    from colonmatch.viewer.endoscopy import VirtualEndoscope

    data = load_result(root)
    if data.camera is None:
        raise SystemExit(f"{root}: no OC cameras (recon/poses.txt) to render from")
    m = next((m for m in data.methods if m.T_ct_oc is not None), None)
    if m is None:
        raise SystemExit(f"{root}: no transforms.npz")
    j = len(data.camera.T_oc_cam) // 2
    T = registered_camera(m.T_ct_oc[m.best], data.camera.T_oc_cam[j])
    t0 = time.perf_counter()
    endo = VirtualEndoscope(ColonMesh(data.vertices, data.faces, data.vertex_normals))
    fov = data.camera.fov_y or np.radians(60)
    endo.render(T, _pinhole(32, 18, fov))          # Open3D builds its BVH on the first cast
    print(f"mesh: {len(data.vertices)} vertices, {len(data.faces)} faces; scene and BVH built "
          f"in {(time.perf_counter() - t0) * 1e3:.0f} ms")
    for w, h in SIZES:
        k = _pinhole(w, h, fov)
        r = endo.render(T, k)                      # warm: rays cached, first-call costs paid
        rays = _rays(endo, T, k)
        endo.mesh.scene.cast_rays(rays)
        t_render, t_cast = [], []
        for _ in range(repeats):                   # interleaved: both see the same load
            t0 = time.perf_counter()
            endo.render(T, k)
            t1 = time.perf_counter()
            endo.mesh.scene.cast_rays(rays)
            t_cast.append(time.perf_counter() - t1)
            t_render.append(t1 - t0)
        render_ms, cast_ms = np.median(t_render) * 1e3, np.median(t_cast) * 1e3
        print(f"{w}x{h}: render {render_ms:6.1f} ms/frame, Open3D cast_rays {cast_ms:6.1f} ms "
              f"(ratio {render_ms / cast_ms:.2f}), wall hit by {r.hit.mean():.0%} of the rays")


def _pinhole(w: int, h: int, fov_y: float):
    from colonmatch.io.intrinsics import Intrinsics

    f = (h / 2) / np.tan(fov_y / 2)
    return Intrinsics(w, h, f, f, (w - 1) / 2, (h - 1) / 2)


def _rays(endo, T: np.ndarray, k):
    """The (H·W, 6) Open3D tensor of the rays ``render`` casts (origin, direction)."""
    import open3d as o3d

    d = endo.renderer.rays(k).reshape(-1, 3) @ np.asarray(T, np.float32)[:3, :3].T
    o = np.broadcast_to(np.asarray(T, np.float32)[:3, 3], d.shape)
    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(np.concatenate([o, d], 1), np.float32))


if __name__ == "__main__":
    main()

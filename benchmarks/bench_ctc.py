"""Benchmark: a 512 x 512 x 400 CT to 370 patches (time, peak memory); phantom accuracy.

The targets are under 30 s and under 4 GB peak on 2 cores. The CT is synthetic but sized and
shaped like an abdominal CTC scan: 0.7 x 0.7 x 1.0 mm voxels, a body ellipse with air around
it and -3024 HU outside the scan circle, a distended colon (a ring of 22 mm radius with
haustral folds, about 1 l), two lung bases cut by the top slice and bowel-gas bubbles. The run
happens in a fresh process so that its peak RSS is the stage's own, reading the file included.

With ``--phantom CASE`` (a case folder from ``colonmatch phantom``; ``--phantom new`` makes a
``paper`` one) it also measures, against the phantom's truth: the patch count, the polyp
patches' centre errors, the surface's distance to the true wall (phantom.stl, median and 95th
percentile, at the mesh vertices and per unit area) and the extent of wall the colonoscope
sweep sees around the target polyp (depth_gt back-projected), from which the default patch
radius is chosen.

    .venv/bin/python benchmarks/bench_ctc.py [--keep DIR] [--phantom CASE|new] [--no-speed]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.special import ndtr

SHAPE_ZYX = (400, 512, 512)
SPACING_XYZ = (0.7, 0.7, 1.0)
RING_R_MM, TUBE_R_MM, FOLD_EVERY_MM, FOLD_H_MM = 110.0, 22.0, 30.0, 5.0


def _slice_hu(k: int, x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """HU of axial slice ``k`` (Y, X): signed distances to each air region, blurred edges."""
    z = k * SPACING_XYZ[2] - 200.0
    # Colon: a ring in the coronal (x, z) plane; folds narrow it every FOLD_EVERY_MM.
    rho = np.hypot(x, z)
    phi = np.arctan2(z, x)
    fold = FOLD_H_MM * np.cos(np.pi * RING_R_MM * phi / FOLD_EVERY_MM) ** 16
    d = np.hypot(rho - RING_R_MM, y) - (TUBE_R_MM - fold)
    # Lung bases above the colon, cut by the top slice; two bowel-gas bubbles.
    for cx in (-80.0, 80.0):
        d = np.minimum(d, np.sqrt(((x - cx) / 60) ** 2 + ((y + 10) / 70) ** 2 + ((z - 230) / 70) ** 2) * 60 - 60)
    for c in ((30.0, -40.0, 20.0), (-20.0, 50.0, -40.0)):
        d = np.minimum(d, np.sqrt((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) - 12.0)
    d = np.minimum(d, (1.0 - np.hypot(x / 170.0, y / 125.0)) * 125.0)   # outside the body: air
    hu = -1000.0 + 1040.0 * ndtr(d / 0.7) + rng.normal(0.0, 20.0, d.shape)
    hu[np.hypot(x, y) > 179.0] = -3024.0                             # outside the scan circle
    return hu.astype(np.int16)


def make_ct(path: Path) -> None:
    import SimpleITK as sitk

    rng = np.random.default_rng(0)
    n_z, n_y, n_x = SHAPE_ZYX
    x = (np.arange(n_x, dtype=np.float32) - n_x / 2) * SPACING_XYZ[0]
    y = (np.arange(n_y, dtype=np.float32) - n_y / 2) * SPACING_XYZ[1]
    X, Y = np.meshgrid(x, y)
    hu = np.empty(SHAPE_ZYX, np.int16)
    for k in range(n_z):
        hu[k] = _slice_hu(k, X, Y, rng)
    image = sitk.GetImageFromArray(hu)
    image.SetSpacing(SPACING_XYZ)
    image.SetOrigin((-179.2, -179.2, -600.0))
    sitk.WriteImage(image, str(path), useCompression=False)


CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from colonmatch.ctc import CTCSettings, extract_ctc
r = extract_ctc(sys.argv[1], sys.argv[2], settings=CTCSettings())
wall = time.perf_counter() - t0
use = resource.getrusage(resource.RUSAGE_SELF)
peak_mb, cpu_s = use.ru_maxrss / 1024.0, use.ru_utime + use.ru_stime
print(json.dumps({"wall_s": wall, "peak_rss_mb": peak_mb, "cpu_s": cpu_s, "timings_s": r.timings_s,
                  "patches": len(r.patches), "lumen_ml": r.lumen_volume_ml, "triangles": r.n_triangles,
                  "area_cm2": r.area_mm2 / 100.0, "points_median": float(sorted(r.patches.n_points)[len(r.patches) // 2])}))
"""


def _area_samples(V: np.ndarray, F: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    tri = V[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(F), n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    return np.einsum("nk,nkd->nd", np.stack([1 - r1, r1 * (1 - r2), r1 * r2], -1), tri[f])


def seen_wall_extent(case: Path, mesh_V: np.ndarray, mesh_F: np.ndarray, anchor_mm: np.ndarray) -> dict:
    """Geodesic distance from the target polyp of the wall the sweep's depth maps see.

    Every depth_gt pixel is back-projected (upper-field intrinsics for interlaced video) and
    put in world mm with trajectory_gt.txt; the CTC mesh's area samples within 1 mm of a seen
    point are the seen wall, measured from the polyp's anchor along the mesh.
    """
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    from colonmatch.ctc.patches import edge_graph
    from colonmatch.io.intrinsics import read_intrinsics
    from colonmatch.io.trajectory import read_tum

    truth = json.loads((case / "truth.json").read_text(encoding="utf-8"))
    K = read_intrinsics(case / "intrinsics.json")
    if truth["video"]["interlaced"]:
        K = K.upper_field()
    _, T_world_cam = read_tum(case / "trajectory_gt.txt")
    seen, depths = [], []
    for k, path in enumerate(sorted((case / "depth_gt").glob("*.npy"))):
        z = np.load(path)[::2, ::2]                       # every other pixel is plenty
        v, u = np.nonzero(np.isfinite(z))
        zz = z[v, u]
        depths.append(zz)
        uu, vv = u * 2.0, v * 2.0
        p_cam = np.stack([(uu - K.cx) / K.fx * zz, (vv - K.cy) / K.fy * zz, zz], -1)
        T = T_world_cam[int(path.stem)] if len(T_world_cam) > int(path.stem) else T_world_cam[k]
        seen.append(p_cam @ T[:3, :3].T + T[:3, 3])
    seen = np.concatenate(seen)
    samples = _area_samples(mesh_V, mesh_F, 400_000, np.random.default_rng(0))
    hit = cKDTree(seen).query(samples, distance_upper_bound=1.0)[0] < 1.0
    graph, _ = edge_graph(mesh_V, mesh_F)
    src = int(cKDTree(mesh_V).query(anchor_mm)[1])
    d_v = dijkstra(graph, directed=True, indices=src)
    d_all = d_v[cKDTree(mesh_V).query(samples)[1]]
    d = d_all[hit]
    area_per_sample = _mesh_area(mesh_V, mesh_F) / len(samples)
    seen_area = hit.sum() * area_per_sample
    # The radius whose geodesic disc best overlaps the seen wall (intersection over union):
    # the patch that holds what the reconstruction holds, and little else.
    radii = np.arange(5.0, 80.1, 2.5)
    iou = np.array([np.count_nonzero(hit & (d_all <= r)) / np.count_nonzero(hit | (d_all <= r)) for r in radii])
    seen_in_disc = np.array([np.count_nonzero(hit & (d_all <= r)) / max(np.count_nonzero(d_all <= r), 1)
                             for r in radii])
    return {"seen_area_mm2": float(seen_area), "equivalent_disc_radius_mm": float(np.sqrt(seen_area / np.pi)),
            "best_iou_radius_mm": float(radii[np.argmax(iou)]), "best_iou": float(iou.max()),
            "iou_by_radius": {float(r): round(float(v), 3) for r, v in zip(radii, iou, strict=True)},
            "disc_seen_fraction_by_radius": {float(r): round(float(v), 3)
                                             for r, v in zip(radii, seen_in_disc, strict=True)},
            "geodesic_percentiles_mm": {q: float(np.percentile(d, q)) for q in (50, 75, 90, 95)},
            "depth_percentiles_mm": {q: float(np.percentile(np.concatenate(depths), q)) for q in (5, 50, 95)}}


def _mesh_area(V: np.ndarray, F: np.ndarray) -> float:
    tri = V[F]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def phantom_figures(case: Path, out: Path) -> None:
    """Run the stage on a phantom case and print the figures its targets are stated in."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    from colonmatch.ctc import CTCSettings, extract_ctc

    t = time.perf_counter()
    r = extract_ctc(case / "ct.nii.gz", out, settings=CTCSettings(), annotations=case / "truth.json",
                    overwrite=True)
    wall_s = time.perf_counter() - t
    truth = json.loads((case / "truth.json").read_text(encoding="utf-8"))
    ps = r.patches
    print(f"phantom {case}: {len(ps)} patches in {wall_s:.1f} s, lumen {r.lumen_volume_ml:.1f} ml, "
          f"{r.n_triangles} triangles; labels " + ", ".join(
              f"{k} {int((ps.labels == k).sum())}" for k in ("polyp", "fold", "wall")))
    for p in truth["polyps"]:
        k = np.flatnonzero(ps.polyp_ids == p["id"])
        err = [float(np.linalg.norm(ps.centers_mm[i] - np.asarray(p["base_center"]))) for i in k]
        print(f"  polyp {p['id']} ({p['diameter_mm']:g} mm): patches {k.tolist()} labelled "
              f"{[str(ps.labels[i]) for i in k]}, centre error {err} mm, {int(ps.n_points[k[0]])} points")
    true_wall = o3d.io.read_triangle_mesh(str(case / "phantom.stl"))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(true_wall))
    mesh = o3d.io.read_triangle_mesh(str(out / "colon.ply"))
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    for name, pts in (("vertices", V), ("per area", _area_samples(V, F, 200_000, np.random.default_rng(1)))):
        d = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
        print(f"  surface to phantom.stl ({name}): median {np.median(d):.3f} mm, p95 "
              f"{np.percentile(d, 95):.3f} mm, max {d.max():.3f} mm   [target: < 0.1, < 0.3]")
    # The closed wall's volume by the divergence theorem (a triangle soup is enough).
    tri = np.asarray(true_wall.vertices)[np.asarray(true_wall.triangles)]
    true_ml = abs(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6000.0
    print(f"  phantom.stl encloses {true_ml:.1f} ml; lumen measured {r.lumen_volume_ml:.1f} ml")
    if (case / "depth_gt").is_dir():
        target = truth.get("target_polyp_id")
        k = int(np.flatnonzero(ps.polyp_ids == target)[0]) if target is not None else 0
        anchor = ps.points(k)[np.argmin(np.linalg.norm(ps.points(k) - ps.centers_mm[k], axis=1))]
        ext = seen_wall_extent(case, V, F, anchor.astype(float))
        print(f"  sweep sees {ext['seen_area_mm2']:.0f} mm^2 of wall around polyp {target}: "
              f"equivalent disc radius {ext['equivalent_disc_radius_mm']:.1f} mm; geodesic distance "
              "from the polyp p50/p75/p90/p95 " + "/".join(
                  f"{v:.1f}" for v in ext["geodesic_percentiles_mm"].values()) + " mm; depth p5/p50/p95 "
              + "/".join(f"{v:.0f}" for v in ext["depth_percentiles_mm"].values()) + " mm")
        nn = cKDTree(ps.centers_mm).query(ps.centers_mm, k=2)[0][:, 1]
        print(f"  centre spacing: mean {nn.mean():.1f} mm, coefficient of variation {nn.std() / nn.mean():.3f}")
        print(f"  best-overlapping geodesic disc: radius {ext['best_iou_radius_mm']:.1f} mm "
              f"(IoU {ext['best_iou']:.2f}); IoU by radius " + ", ".join(
                  f"{r:g}:{v:.2f}" for r, v in ext["iou_by_radius"].items() if r % 10 == 0)
              + "; seen share of the disc " + ", ".join(
                  f"{r:g}:{v:.2f}" for r, v in ext["disc_seen_fraction_by_radius"].items() if r % 5 == 0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=Path, help="keep the CT and the CTC folder here")
    ap.add_argument("--phantom", help="a phantom case folder, or 'new' to make a paper phantom")
    ap.add_argument("--no-speed", action="store_true", help="skip the 512x512x400 speed run")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench_ctc_"))
    work.mkdir(parents=True, exist_ok=True)
    if args.phantom:
        case = Path(args.phantom)
        if args.phantom == "new":
            from colonmatch.phantom import make_phantom

            case = work / "phantom"
            if not (case / "truth.json").exists():
                make_phantom(case, seed=0, preset="paper", overwrite=True, progress=False)
        phantom_figures(case, work / "phantom_ctc")
    if args.no_speed:
        return
    ct = work / "ct.nii"
    if not ct.exists():
        t = time.perf_counter()
        make_ct(ct)
        print(f"made {SHAPE_ZYX[::-1]} CT in {time.perf_counter() - t:.1f} s: {ct}")
    env = dict(os.environ, OMP_NUM_THREADS="2", OPENBLAS_NUM_THREADS="2", MKL_NUM_THREADS="2")
    out = work / "ctc"
    if out.exists():
        import shutil

        shutil.rmtree(out)
    proc = subprocess.run([sys.executable, "-c", CHILD, str(ct), str(out)], env=env, capture_output=True,
                          text=True, check=False)
    if proc.returncode:
        sys.exit(proc.stderr)
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"CTC 512x512x400 -> {r['patches']} patches: {r['wall_s']:.1f} s wall (imports included), "
          f"peak RSS {r['peak_rss_mb'] / 1024:.2f} GB   [target: < 30 s, < 4 GB]; "
          f"CPU {r['cpu_s']:.1f} s (a shared machine stretches wall time, not CPU time)")
    print("  steps: " + ", ".join(f"{k} {v:.1f} s" for k, v in r["timings_s"].items()))
    print(f"  lumen {r['lumen_ml']:.0f} ml, wall {r['area_cm2']:.0f} cm^2, {r['triangles']} triangles, "
          f"median {r['points_median']:.0f} points a patch")
    if not args.keep:
        import shutil

        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

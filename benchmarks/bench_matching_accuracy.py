"""Accuracy of every method: which patch does an OC-like cloud of a polyp match?

Random phantoms (``colonmatch.phantom.make_phantom(preset="random")``, polyps 5-20 mm),
their CTC patches (``colonmatch.ctc.extract_ctc``, 370 patches), and for each polyp
OC-like clouds cut from the true wall (phantom.stl): the wall seen from a camera 15-35 mm
from the polyp, within the patch radius of the polyp's top along the wall (as the run crops a
reconstruction), 0.25 mm noise, 3 % outliers, a random similarity with scale 0.6-1.8. Reports top-1 / top-5 among all patches, top-1 among the reported
polyps, and the time per cloud, per method.

    python benchmarks/bench_matching_accuracy.py --clouds 20 --methods matcher,cpd
    python benchmarks/bench_matching_accuracy.py --synthetic   # no phantom/CTC stage needed
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def phantom_cases(work: Path, radius_mm: float, n_clouds: int, views_per_polyp: int):
    """Yield (patches, surface mesh, wall mesh, polyps [(patch index, center, normal)])."""
    import open3d as o3d

    from colonmatch.ctc import CTCSettings, extract_ctc, load_patches
    from colonmatch.phantom.make import make_phantom

    seed, made = 0, 0
    while made < n_clouds:
        case, ctc = work / f"phantom{seed}", work / f"ctc{seed}"
        if not (ctc / "patches.npz").exists():
            make_phantom(case, seed=seed, preset="random", overwrite=True, progress=False,
                         width=160, height=64, n_frames=2)
            extract_ctc(case / "ct.nii.gz", ctc, settings=CTCSettings(patch_radius_mm=radius_mm),
                        annotations=case / "truth.json", overwrite=True)
        patches = load_patches(ctc)
        wall = o3d.io.read_triangle_mesh(str(case / "phantom.stl"))
        colon = o3d.io.read_triangle_mesh(str(ctc / "colon.ply"))
        truth = json.loads((case / "truth.json").read_text(encoding="utf-8"))
        polyps = []
        for p in truth["polyps"]:
            idx = np.flatnonzero(patches.polyp_ids == p["id"])
            if len(idx):
                polyps.append((int(idx[0]), np.array(p["base_center"]), np.array(p["normal"]),
                               float(p["diameter_mm"])))
        yield f"phantom{seed}", patches, colon, wall, polyps
        made += len(polyps) * views_per_polyp
        seed += 1


def synthetic_cases(radius_mm: float, n_clouds: int, views_per_polyp: int):
    from tests.fixtures.synthetic.colon import extract_patches, synthetic_colon

    seed, made = 0, 0
    while made < n_clouds:
        col = synthetic_colon(seed, n_polyps=3)
        patches = extract_patches(col, radius_mm=radius_mm)
        polyps = [(i, col.polyp_centers[i], col.polyp_normals[i], float(col.polyp_diameters[i]))
                  for i in range(len(col.polyp_centers))]
        yield f"synthetic{seed}", patches, col.mesh, col.mesh, polyps
        made += len(polyps) * views_per_polyp
        seed += 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clouds", type=int, default=20)
    ap.add_argument("--views-per-polyp", type=int, default=2)
    ap.add_argument("--methods", default="matcher,cpd")
    ap.add_argument("--radius", type=float, default=17.0, help="patch radius, mm (CTC default)")
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--synthetic", action="store_true", help="synthetic tubes, not phantoms")
    ap.add_argument("--work", type=Path, default=None, help="folder for phantoms (cached)")
    ap.add_argument("--json", type=Path, default=None, help="write the per-cloud records here")
    ap.add_argument("--resume", action="store_true",
                    help="keep the records already in --json and go on from the next cloud")
    ap.add_argument("--set", action="append", default=[], metavar="STAGE.FIELD=VALUE",
                    help="override a setting, e.g. matcher.icp_scale=False (an ablation)")
    args = ap.parse_args()

    from colonmatch.registration.settings import ScoreSettings
    from colonmatch.scoring import score
    from tests.fixtures.synthetic.colon import cut_oc_view

    methods = tuple(args.methods.split(","))
    settings = ScoreSettings(progress=False)
    for kv in args.set:
        import ast
        import dataclasses

        key, value = kv.split("=", 1)
        stage, field = key.split(".")
        sub = dataclasses.replace(getattr(settings, stage), **{field: ast.literal_eval(value)})
        settings = dataclasses.replace(settings, **{stage: sub})
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_acc_"))
    cases = (synthetic_cases(args.radius, args.clouds, args.views_per_polyp) if args.synthetic
             else phantom_cases(work, args.radius, args.clouds, args.views_per_polyp))
    records = []
    if args.resume and args.json and args.json.is_file():
        records = json.loads(args.json.read_text(encoding="utf-8"))
        if any(set(methods) - set(r) for r in records):
            sys.exit(f"{args.json}: its records lack some of the methods {methods}")
    done = len(records)
    n_seen = 0
    for name, patches, colon, wall, polyps in cases:
        polyp_idx = np.flatnonzero(np.asarray(patches.polyp_ids) >= 0)
        for j, (pidx, center, normal, diam) in enumerate(polyps):
            for v in range(args.views_per_polyp):
                if len(records) >= args.clouds:
                    break
                n_seen += 1
                if n_seen <= done:          # resumed: this cloud is already scored
                    continue
                view = cut_oc_view(wall, center, normal, seed=1000 * j + v + 7,
                                   radius_mm=patches.radius_mm, n_points=args.points,
                                   geodesic=not args.synthetic)
                table = score(view.points, patches, methods=methods, surface=colon,
                              normals=view.normals, settings=settings)
                rec = dict(case=name, patch=pidx, diameter_mm=diam, view=v,
                           scale=float(np.cbrt(np.linalg.det(view.T_ct_oc[:3, :3]))))
                for m in table.methods:
                    sig = m.sigma
                    rec[m.method] = dict(
                        rank=int(m.rank[pidx]),
                        polyp_top1=bool(polyp_idx[np.argmin(sig[polyp_idx])] == pidx),
                        time_s=m.time_s, sigma=float(sig[pidx]), sigma_min=float(sig.min()),
                        sigmas=[round(float(x), 5) for x in sig])
                rec["polyp_patches"] = polyp_idx.tolist()
                records.append(rec)
                line = " ".join(f"{m}: rank {rec[m]['rank']:3d} polyp-top1 "
                                f"{int(rec[m]['polyp_top1'])} {rec[m]['time_s']:5.1f}s"
                                for m in methods)
                if args.json:
                    args.json.write_text(json.dumps(records, indent=1), encoding="utf-8")
                print(f"[{len(records):2d}] {name} patch {pidx} ({diam:.1f} mm) view {v}: {line}",
                      flush=True)
    print_table(records, methods, args)
    if args.json:
        args.json.write_text(json.dumps(records, indent=1), encoding="utf-8")


def print_table(records, methods, args) -> None:
    """The markdown accuracy table."""
    print(f"\n{len(records)} clouds, {args.radius:g} mm patches, "
          f"{'synthetic tubes' if args.synthetic else 'random phantoms'}\n")
    print("| method | top-1 all patches | top-5 all patches | top-1 reported polyps | time/cloud s |")
    print("|---|---|---|---|---|")
    for m in methods:
        r = np.array([x[m]["rank"] for x in records])
        p = np.array([x[m]["polyp_top1"] for x in records])
        t = np.array([x[m]["time_s"] for x in records])
        print(f"| {m} | {np.mean(r == 1):.0%} ({(r == 1).sum()}/{len(r)}) | {np.mean(r <= 5):.0%} "
              f"| {p.mean():.0%} ({p.sum()}/{len(p)}) | {np.mean(t):.1f} |")


if __name__ == "__main__":
    t0 = time.time()
    main()
    print(f"\ntotal {time.time() - t0:.0f} s")

"""The benchmark suite: random phantoms, every method, ground-truth and tracked poses.

    python benchmarks/bench_suite.py --n 30 --out bench_out [--size 1280x360 --frames 32]
                                     [--poses gt track] [--negatives 3] [--processes 1]
                                     [--rescore matcher]

Generates (or reuses) ``n`` random phantoms with a sweep at one of their polyps, plus
``negatives`` phantoms whose sweep looks at a fold, runs `colonmatch batch` over them (resumable:
rerun the same command after a crash) and prints: top-1 / top-5 identification of the true
polyp among all patches, top-1 among the reported polyps, the σ ratio to the nearest wrong polyp,
failures with their cause, time per case by stage, and for the fold sweeps how confidently
each method refuses to call a polyp.
"""

from __future__ import annotations

import argparse
import csv
import time
from collections import defaultdict
from pathlib import Path

import numpy as np


def make_cases(out: Path, n: int, negatives: int, size: str, frames: int) -> list[Path]:
    from colonmatch.phantom import make_phantom

    w, h = (int(v) for v in size.split("x"))
    cases = []
    specs = [(f"random_{s:03d}", s, "polyp") for s in range(n)]
    specs += [(f"fold_{s:03d}", 1000 + s, "fold") for s in range(negatives)]
    for name, seed, target in specs:
        path = out / "cases_in" / name
        if not (path / "truth.json").is_file():
            t = time.perf_counter()
            make_phantom(path, seed=seed, preset="random", width=w, height=h, n_frames=frames,
                         sweep_target=target, overwrite=True, progress=False)
            print(f"phantom {name}: {time.perf_counter() - t:.0f} s", flush=True)
        cases.append(path)
    return cases


def summarise(table: Path, batch_dir: Path) -> None:
    from colonmatch.run.record import load_run_record
    from colonmatch.scoring import load_summary

    rows = list(csv.DictReader(open(table)))
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [r for r in rows if r["status"] != "ok"]
    pos = [r for r in ok if r["case"].startswith("random_")]
    neg = [r for r in ok if r["case"].startswith("fold_")]
    groups = defaultdict(list)
    for r in pos:
        groups[(r["poses"], r["method"])].append(r)
    print("\n| poses | method | cases | top-1 all patches | top-5 all patches | top-1 reported polyps "
          "| median σ ratio nearest wrong polyp | median time (s) |")
    print("|---|---|---|---|---|---|---|---|")
    for (p, m), rs in sorted(groups.items()):
        top1 = np.mean([int(r["top1"]) for r in rs])
        top5 = np.mean([int(r["top5"]) for r in rs])
        rep = [int(r["top1_reported"]) for r in rs if r["top1_reported"] != "" and r["ratio_nearest_wrong_polyp"]]
        ratios = [float(r["ratio_nearest_wrong_polyp"]) for r in rs if r["ratio_nearest_wrong_polyp"]]
        print(f"| {p} | {m} | {len(rs)} | {top1:.0%} | {top5:.0%} | "
              f"{(np.mean(rep) if rep else float('nan')):.0%} ({len(rep)} with ≥ 2 polyps) | "
              f"{(np.median(ratios) if ratios else float('nan')):.2f} | "
              f"{np.median([float(r['time_s']) for r in rs]):.1f} |")
    if neg:
        print("\nNegative case (sweep at a fold): share of runs whose best patch is not a polyp, and the "
              "softmax probability the method puts on its best polyp patch")
        ng = defaultdict(list)
        for r in neg:
            ng[(r["poses"], r["method"])].append(r)
        for (p, m), rs in sorted(ng.items()):
            probs = []
            for r in rs:
                which = load_summary(batch_dir / "cases" / f"{r['case']}__{p}" / "score")[m].which_polyp
                probs.append(which.probability if which else float("nan"))
            refused = np.mean([r["best_label"] != "polyp" for r in rs])
            print(f"  {p:5s} {m:10s} refused {refused:.0%}, p(best polyp) median {np.nanmedian(probs):.2f}")
    print("\nFailures:")
    for r in failed:
        print(f"  {r['case']} ({r['poses']}): {r['status'][:300]}")
    for r in pos:
        if r["top1"] == "0" and r["method"] == "matcher":
            print(f"  {r['case']} ({r['poses']}) matcher: true polyp ranked {r['correct_rank']}, "
                  f"best patch {r['best_patch']} ({r['best_label']})")
    stages = defaultdict(list)
    for d in (batch_dir / "cases").glob("*/run.json"):
        for k, v in load_run_record(d.parent).timings_s.items():
            stages[k].append(v)
    print("\nTime per case by stage (median s): " + ", ".join(
        f"{k} {np.median(v):.1f}" for k, v in sorted(stages.items())))


def main() -> None:
    from colonmatch.run.batch import run_batch
    from colonmatch.run.settings import RUN_METHODS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--negatives", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("bench_out"))
    ap.add_argument("--size", default="1280x360")
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--poses", nargs="+", default=["gt", "track"])
    ap.add_argument("--methods", nargs="+", default=list(RUN_METHODS))
    ap.add_argument("--processes", type=int, default=1)
    ap.add_argument("--rescore", nargs="*", default=[], help="methods to score again in finished cases")
    args = ap.parse_args()
    cases = make_cases(args.out, args.n, args.negatives, args.size, args.frames)
    t = time.perf_counter()
    r = run_batch(cases, args.out / "batch", poses=args.poses, methods=args.methods, processes=args.processes,
                  rescore=args.rescore)
    print(f"batch: {r.n_done} run, {r.n_skipped} reused, {r.n_failed} failed, {time.perf_counter() - t:.0f} s")
    summarise(r.table, args.out / "batch")


if __name__ == "__main__":
    main()

"""Stage profile of the whole job: wall and CPU seconds per stage, beside the plane sweep's wall.

Two cases: the `paper` phantom (as `make demo` makes it: 1920×540 interlaced, 48 frames;
``--size 960x270 --frames 32`` is faster) and a small progressive `random` phantom (476×476,
10 frames: 475×475 made even). Each is reconstructed with ground-truth poses
(metric: no method changes scale) and with tracked ones (free scale). The stages run as
`run_case` runs them; the reconstruction is one `reconstruct` call, whose `timings_s` give
the walls of frames / tracking / plane sweep / fusion, while the CPU of each is summed over
its stage functions, wrapped where `reconstruct` looks them up. CPU is this process's
(`time.process_time`, every thread) plus its children's: 2.0 on this machine means both
cores were busy. The machine is shared: compare the ratios, not the seconds.

    .venv/bin/python benchmarks/bench_stages.py [--out /tmp/bench_stages] [--size 960x270]
        [--frames 32] [--cases paper progressive] [--poses gt track] [--methods ...] [--pycpd]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import time
from collections import defaultdict
from pathlib import Path
from unittest import mock

from bench_planesweep import bench_stereobm

from colonmatch.run.settings import RUN_METHODS

TARGETS = {"matcher": 20.0, "icp-point": 10.0, "icp-plane": 10.0, "gicp": 10.0}   # seconds
CASES = {"paper": dict(preset="paper", seed=0),
         "progressive": dict(preset="random", seed=0, width=476, height=476, n_frames=10,
                             interlaced=False)}


def cpu_s() -> float:
    t = os.times()
    return time.process_time() + t.children_user + t.children_system


class Probe:
    """Wall and CPU seconds of named stages, summed over every call."""

    def __init__(self):
        self.wall, self.cpu, self.n_eval = defaultdict(float), defaultdict(float), 0

    @contextlib.contextmanager
    def __call__(self, name: str):
        w, c = time.perf_counter(), cpu_s()
        try:
            yield
        finally:
            self.wall[name] += time.perf_counter() - w
            self.cpu[name] += cpu_s() - c

    def patched(self, module, attrs: dict[str, str]) -> contextlib.ExitStack:
        """``module.attr`` replaced by a timed wrapper for each attr → stage name."""
        stack = contextlib.ExitStack()
        for attr, name in attrs.items():
            def timed(*a, _fn=getattr(module, attr), _name=name, **k):
                if _fn.__name__ == "plane_sweep":   # view·plane·pixel evaluations, as bench_planesweep counts
                    self.n_eval += (len(a[1]) + 1) * k["settings"].n_planes * a[0].size
                with self(_name):
                    return _fn(*a, **k)
            stack.enter_context(mock.patch.object(module, attr, timed))
        return stack


def run_poses(case, out: Path, ctc, mode: str, methods) -> tuple[list, float, float, float]:
    """Reconstruction, crop, scoring per method and report, as `run_case` runs them.

    Returns rows (stage, wall s, CPU s, (target, met) or None), the plane sweep's wall, its
    rate in view·plane·pixel evaluations per second, and the wall of these stages, all told.
    """
    import json

    import numpy as np

    import colonmatch.recon.pipeline as pipeline
    import colonmatch.recon.stages as recon_stages
    from colonmatch.io.ply import read_ply, to_triangle_mesh
    from colonmatch.recon import ReconSettings, reconstruct
    from colonmatch.recon.crop import crop_view
    from colonmatch.recon.frames import FrameSettings
    from colonmatch.registration.settings import ScoreSettings, resolve_score_settings
    from colonmatch.run.report import write_report
    from colonmatch.scoring import paper_figures, score, target_polyp

    probe, rows = Probe(), []
    # A progressive case as `colonmatch reconstruct --progressive` takes it: full frames, half size.
    progressive = not json.loads((case.root / "phantom.json").read_text(encoding="utf-8"))["interlaced"]
    frames = FrameSettings(upper_field=False, scale=(0.5, 0.5)) if progressive else FrameSettings()
    stages = {"load_frames": "frames", "_given_poses": "tracking", "check_parallax": "tracking",
              "estimate_depth_range": "depth range", "fuse_depth_maps": "fusion"}
    # The stateful stages (recon.stages: the tracker, the plane sweep) call their own.
    stateful = {"track_camera": "tracking", "sweep_operands": "plane sweep",
                "plane_sweep": "plane sweep"}
    metric = mode == "gt"
    with (probe.patched(pipeline, stages), probe.patched(recon_stages, stateful),
          probe("reconstruct")):
        recon = reconstruct(case.frames, case.intrinsics, out / "recon",
                            poses=case.poses if metric else None,
                            settings=ReconSettings(frames=frames), overwrite=True)
    t = recon.timings_s
    walls = {"frames": t["frames"], "tracking": t["tracking"], "depth range": probe.wall["depth range"],
             "plane sweep": t["plane_sweep"], "fusion": t["fusion"]}
    n, (h, w) = len(recon.T_world_cam), next(iter(recon.depth.values())).shape
    per_frame = walls["tracking"] / n
    targets = {"tracking": (f"≤ 0.2 s/frame at 960×270 ({per_frame:.3f} at {w}×{h})",
                            per_frame <= 0.2) if not metric else None,
               "fusion": ("≤ 0.3× sweep", walls["fusion"] <= 0.3 * walls["plane sweep"])}
    for name, wall in walls.items():
        rows.append((f"{mode}: {name}", wall, probe.cpu[name], targets.get(name)))
    rows.append((f"{mode}: reconstruct, all (files written)", probe.wall["reconstruct"],
                 probe.cpu["reconstruct"], None))
    with probe("crop"):
        crop = crop_view(recon.cloud, recon.T_world_cam, radius=ctc.patches.radius_mm if metric else None)
    rows.append((f"{mode}: crop ({len(crop.cloud.points)} points)", probe.wall["crop"], probe.cpu["crop"], None))
    mesh = to_triangle_mesh(read_ply(ctc.out_dir / "colon.ply"))
    settings = resolve_score_settings(ScoreSettings(progress=False), metric=metric)
    tables = []
    for m in methods:
        with probe(m):
            tables.append(score(crop.cloud, ctc.patches, methods=(m,), surface=mesh, settings=settings))
        target = (f"≤ {TARGETS[m]:g} s", probe.wall[m] <= TARGETS[m]) if m in TARGETS else None
        rows.append((f"{mode}: score {m}", probe.wall[m], probe.cpu[m], target))
    table = dataclasses.replace(tables[0], methods=tuple(t.methods[0] for t in tables),
                                settings={k: v for t in tables for k, v in t.settings.items()})
    with probe("report"):
        write_report(out, table=table, figures=paper_figures(table, target_polyp(case.truth)),
                     cloud_world=np.asarray(recon.cloud.points), T_world_cam=recon.T_world_cam,
                     timings={}, view_dir=".", case_name="case", diameters={})
    rows.append((f"{mode}: report", probe.wall["report"], probe.cpu["report"], None))
    total = probe.wall["reconstruct"] + probe.wall["crop"] + probe.wall["report"] + sum(
        probe.wall[m] for m in methods)
    return rows, walls["plane sweep"], probe.n_eval / walls["plane sweep"], total


def print_rows(rows: list, sweep_wall: float | None) -> None:
    for name, wall, cpu, target in rows:
        ratio = "" if sweep_wall is None else f"{wall / sweep_wall:.2f}"
        tgt = "" if target is None else f"{target[0]}: {'met' if target[1] else 'NOT met'}"
        print(f"| {name} | {wall:.2f} | {cpu:.2f} | {cpu / max(wall, 1e-9):.2f} | {ratio} | {tgt} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_stages"), help="phantoms reused")
    ap.add_argument("--size", default="1920x540", help="the paper phantom's frame size WxH")
    ap.add_argument("--frames", type=int, default=48, help="the paper phantom's frame count")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--poses", nargs="+", default=["gt", "track"], choices=["gt", "track"])
    ap.add_argument("--methods", nargs="+", default=list(RUN_METHODS))
    ap.add_argument("--pycpd", action="store_true", help="also score with pycpd (slow)")
    args = ap.parse_args()
    from colonmatch.ctc import extract_ctc
    from colonmatch.phantom import make_phantom
    from colonmatch.run.case import find_case

    methods = args.methods + ["pycpd"] * args.pycpd
    w, h = (int(v) for v in args.size.lower().split("x"))
    rate_bm = bench_stereobm(25)
    print(f"OpenCV StereoBM (Motorcycle 741×500, 128 disparities, as bench_planesweep): "
          f"{rate_bm:.3g} evaluations/s in this run; {os.cpu_count()} CPUs")
    for name in args.cases:
        kw = dict(CASES[name], **(dict(width=w, height=h, n_frames=args.frames) if name == "paper" else {}))
        folder = args.out / f"{name}_{kw.get('width', 1920)}x{kw.get('height', 540)}_{kw.get('n_frames', 48)}"
        probe, head = Probe(), []
        if not (folder / "case" / "phantom.json").is_file():
            with probe("phantom"):
                make_phantom(folder / "case", progress=False, overwrite=True, **kw)
            head.append(("phantom (not in the ratio)", probe.wall["phantom"], probe.cpu["phantom"], None))
        case = find_case(folder / "case", poses="gt")
        with probe("ctc"):
            ctc = extract_ctc(case.ct, folder / "ctc", annotations=case.annotations, overwrite=True)
        head.append((f"ctc ({len(ctc.patches)} patches)", probe.wall["ctc"], probe.cpu["ctc"], None))
        print(f"\n### {name}: {folder.name}\n")
        print("| stage | wall s | CPU s | CPU/wall | wall / plane-sweep wall | target |")
        print("|---|---|---|---|---|---|")
        print_rows(head, None)
        for mode in args.poses:
            rows, sweep_wall, rate, total = run_poses(case, folder / f"result_{mode}", ctc, mode, methods)
            print_rows(rows, sweep_wall)
            print(f"| {mode}: plane sweep rate {rate:.3g} evaluations/s = {rate / rate_bm:.2f}× "
                  f"StereoBM | | | | | |")
            if mode == "gt" and "phantom" in probe.wall:   # what `make demo` runs
                total += sum(r[1] for r in head)
                demo = name == "paper" and (w, h, args.frames) == (1920, 540, 48) and methods == list(RUN_METHODS)
                note = "≤ 90 s: " + ("met" if total <= 90 else "NOT met") if demo else "(not the demo's inputs)"
                print(f"| gt: phantom → report, as make demo | {total:.2f} | | | | {note} |")


if __name__ == "__main__":
    main()

"""Camera tracking beside a peer: our KLT tracker and COLMAP's incremental mapper (pycolmap).

Both see the same frames: the video decoded and prepared as `reconstruct` prepares it (upper
field, half width, undistorted, grayscale; progressive cases full frames at half size), with
the same highlight masks, and the same pinhole intrinsics, which COLMAP holds fixed. Per case:
frames registered, ATE and wall time. ATE: as `evo_ape --align --correct_scale` computes it
(`colonmatch.recon.evaluate.absolute_trajectory_error`): the registered camera centres aligned
to the true ones by one similarity (Umeyama 1991, with scale), then the RMS of the
camera-centre errors, in mm and over the true path length of those frames.

Wall times: ours is `track_camera` alone (as `reconstruct` times "tracking"; no plane sweep);
COLMAP's is SIFT extraction + sequential matching + incremental mapping (CPU), not the writing
of the frames to PNG. The machine is shared: compare within a case, not across runs.

COLMAP runs twice (``PEERS``): ``colmap`` with its defaults but for the fixed PINHOLE camera
and the masks; ``colmap-lowtex`` with SIFT's peak threshold at 0.002 (not 0.0067) and the
initial pair's angle at 4° (not 16°). With the defaults, of suite cases 000-004 one broke
into 3 models (13 of 32 frames in the largest) and two registered every frame on a wrong,
smoothly bent path (ATE 11-13 mm at 0.75 px reprojection error). The low-texture settings
were chosen on those three cases; cases from 005 on were not looked at when choosing.

pycolmap is optional (``pip install -e '.[peer]'``):

    .venv/bin/python benchmarks/bench_tracking_peer.py [--cases /work/suite/cases_in] [--n 5]
        [--work /tmp/bench_tracking_peer] [--peers colmap colmap-lowtex] [--seed 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from colonmatch.errors import InputError
from colonmatch.io.intrinsics import read_intrinsics
from colonmatch.io.trajectory import read_tum
from colonmatch.recon.evaluate import absolute_trajectory_error
from colonmatch.recon.frames import Frames, FrameSettings, load_frames
from colonmatch.recon.tracking import track_camera


@dataclasses.dataclass(frozen=True)
class TrackRun:
    """Attributes:
        T_world_cam: (N, 4, 4) poses, NaN where a frame was not registered.
        wall_s: seconds of the tracking itself.
        cpu_s: CPU seconds of it (every thread), less sensitive to a loaded machine.
        note: stage times or why it failed.
    """

    T_world_cam: np.ndarray
    wall_s: float
    cpu_s: float
    note: str = ""

    @property
    def registered(self) -> np.ndarray:
        return np.isfinite(self.T_world_cam[:, 0, 0])


@dataclasses.dataclass(frozen=True)
class ColmapSettings:
    """What the peer runs with (printed with the table).

    Attributes:
        use_masks: hide the highlights from SIFT, as our tracker never tracks them.
        overlap: sequential matching of each frame with its next ``overlap`` frames.
        init_min_tri_angle: degrees between the rays of the initial pair (COLMAP: 16).
        peak_threshold: SIFT's difference-of-Gaussian threshold (COLMAP: 0.02 / 3); lower
            finds more features on weak texture.
        seed: COLMAP's random seed (RANSAC, mapper).
    """

    use_masks: bool = True
    overlap: int = 10
    init_min_tri_angle: float = 16.0
    peak_threshold: float = 0.02 / 3
    seed: int = 0


# COLMAP's defaults (but the fixed camera and masks), and with a lower SIFT threshold and a
# smaller initial angle: on these weakly textured 480×135 frames the defaults find ~400 points
# and may start from a wrong pair (suite cases 001, 002, 004; see the module docstring).
PEERS = {"colmap": ColmapSettings(),
         "colmap-lowtex": ColmapSettings(peak_threshold=0.002, init_min_tri_angle=4.0)}


def case_frames(case: Path) -> Frames:
    """The frames `reconstruct` sees for a phantom case (as `colonmatch reconstruct` takes it)."""
    progressive = not json.loads((case / "phantom.json").read_text(encoding="utf-8"))["interlaced"]
    settings = FrameSettings(upper_field=False, scale=(0.5, 0.5)) if progressive else FrameSettings()
    return load_frames(case / "video.mp4", read_intrinsics(case / "intrinsics.json"),
                       settings=settings)


def run_ours(fr: Frames, seed: int) -> TrackRun:
    t, c = time.perf_counter(), time.process_time()
    try:
        T, note = track_camera(fr, seed=seed).T_world_cam, ""
    except InputError as e:
        T, note = np.full((len(fr), 4, 4), np.nan), str(e)
    return TrackRun(T, time.perf_counter() - t, time.process_time() - c, note)


def _write_images(fr: Frames, work: Path, use_masks: bool) -> tuple[Path, Path | None]:
    import cv2

    images, masks = work / "images", work / "masks"
    images.mkdir(parents=True)
    if use_masks:
        masks.mkdir()
    for i, g in enumerate(fr.gray):
        cv2.imwrite(str(images / f"{i:06d}.png"), g)
        if use_masks:       # COLMAP drops features where the mask is 0
            cv2.imwrite(str(masks / f"{i:06d}.png.png"), np.where(fr.invalid[i], 0, 255)
                        .astype(np.uint8))
    return images, masks if use_masks else None


def run_colmap(fr: Frames, work: Path, settings: ColmapSettings) -> TrackRun:
    """COLMAP on ``fr``: fixed PINHOLE camera, SIFT, sequential matching, incremental mapper."""
    import pycolmap

    pycolmap.logging.minloglevel = pycolmap.logging.WARNING
    if work.exists():
        shutil.rmtree(work)
    images, masks = _write_images(fr, work, settings.use_masks)
    db, sparse = work / "database.db", work / "sparse"
    sparse.mkdir()
    k = fr.intrinsics
    # COLMAP puts the centre of the top-left pixel at (0.5, 0.5), OpenCV (and we) at (0, 0).
    reader = pycolmap.ImageReaderOptions(
        camera_model="PINHOLE", camera_params=f"{k.fx},{k.fy},{k.cx + 0.5},{k.cy + 0.5}")
    if masks is not None:
        reader.mask_path = masks
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.sift.peak_threshold = settings.peak_threshold
    pairing = pycolmap.SequentialPairingOptions(overlap=settings.overlap)
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = settings.seed
    mapping = pycolmap.IncrementalPipelineOptions(
        ba_refine_focal_length=False, ba_refine_principal_point=False,
        ba_refine_extra_params=False, random_seed=settings.seed)
    mapping.mapper.abs_pose_refine_focal_length = False
    mapping.mapper.abs_pose_refine_extra_params = False
    mapping.mapper.init_min_tri_angle = settings.init_min_tri_angle
    pycolmap.set_random_seed(settings.seed)

    stages, t, c = {}, time.perf_counter(), time.process_time()
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction,
                              device=pycolmap.Device.cpu)
    stages["sift"], t = time.perf_counter() - t, time.perf_counter()
    pycolmap.match_sequential(db, pairing_options=pairing, verification_options=verification,
                              device=pycolmap.Device.cpu)
    stages["match"], t = time.perf_counter() - t, time.perf_counter()
    models = pycolmap.incremental_mapping(db, images, sparse, options=mapping)
    stages["map"] = time.perf_counter() - t
    wall, cpu = sum(stages.values()), time.process_time() - c
    note = " ".join(f"{k} {v:.1f} s" for k, v in stages.items())

    T = np.full((len(fr), 4, 4), np.nan)
    if not models:
        return TrackRun(T, wall, cpu, note + "; no model")
    largest = max(models.values(), key=lambda r: r.num_reg_images())
    for image in largest.images.values():
        if image.has_pose:
            T_cam_world = np.eye(4)
            T_cam_world[:3] = image.cam_from_world().matrix()
            T[int(Path(image.name).stem)] = np.linalg.inv(T_cam_world)
    if len(models) > 1:
        note += f"; {len(models)} models, largest kept"
    return TrackRun(T, wall, cpu, note)


def ate(run: TrackRun, T_gt: np.ndarray) -> tuple[float, float]:
    """(ATE mm, ATE / true path length) over the registered frames; NaN below 3 frames."""
    ok = run.registered
    if ok.sum() < 3:
        return float("nan"), float("nan")
    rmse, path = absolute_trajectory_error(run.T_world_cam[ok], T_gt[ok])
    return rmse, rmse / path


def ready_cases(root: Path, n: int) -> list[Path]:
    cases = sorted(p for p in root.iterdir() if (p / "truth.json").is_file())
    if len(cases) < n:
        sys.exit(f"{root}: {len(cases)} ready cases (with truth.json), {n} asked")
    return cases[:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=Path, default=Path("/work/suite/cases_in"))
    ap.add_argument("--n", type=int, default=5, help="The first N ready cases.")
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench_tracking_peer"))
    ap.add_argument("--peers", nargs="+", choices=tuple(PEERS), default=list(PEERS))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    try:
        import pycolmap
    except ImportError:
        sys.exit("pycolmap is not installed: pip install -e '.[peer]' (pycolmap==4.2.1); "
                 "it is an optional extra, only this benchmark needs it")
    peers = {name: dataclasses.replace(PEERS[name], seed=args.seed) for name in args.peers}
    print(f"pycolmap {pycolmap.__version__}, both on {os.cpu_count()} cores")
    for name, s in peers.items():
        print(f"  {name}: {s}")
    print("ATE: Umeyama similarity with scale on the registered frames (centres + camera "
          "axes), RMS of the camera-centre errors in mm and / true path length")

    cols = ("reg", "ATE mm", "ATE/path", "wall s", "cpu s")
    fmt = ("{:>4.0f}", "{:>7.3f}", "{:>8.4f}", "{:>6.1f}", "{:>6.1f}")
    head = " ".join(f"{c:>{len(f.format(0))}}" for c, f in zip(cols, fmt, strict=True))

    def cells(values) -> str:
        """One line's cells, a block of ``cols`` per tracker."""
        return " | ".join(" ".join(f.format(v) for f, v in zip(fmt, values[i:i + len(fmt)],
                                                               strict=True))
                          for i in range(0, len(values), len(fmt)))

    names = ["ours", *peers]
    table = [f"{'':<22} | " + " | ".join(f"{n:^{len(head)}}" for n in names),
             f"{'case':<11} {'frames':>10} | " + " | ".join([head] * len(names))]
    rows = []
    for case in ready_cases(args.cases, args.n):
        fr = case_frames(case)
        _, T_gt = read_tum(case / "trajectory_gt.txt")
        runs = {"ours": run_ours(fr, args.seed)}
        runs.update({n: run_colmap(fr, args.work / case.name / n, s) for n, s in peers.items()})
        rows.append([v for r in runs.values()
                     for v in (r.registered.sum(), *ate(r, T_gt), r.wall_s, r.cpu_s)])
        h, w = fr.gray.shape[1:]
        table.append(f"{case.name:<11} {f'{len(fr)} {w}x{h}':>10} | {cells(rows[-1])}")
        print(table[-1], flush=True)
        print("    " + "; ".join(f"{k}: {r.note or 'ok'}" for k, r in runs.items()), flush=True)
    table.append(f"{'median':<22} | {cells(np.nanmedian(np.array(rows, dtype=float), axis=0))}")
    print("\n" + "\n".join(table))


if __name__ == "__main__":
    main()

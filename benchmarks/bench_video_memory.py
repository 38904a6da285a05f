"""Peak memory of video in: a 10-minute 1920×1080 video through the streamed frames.

Makes once (cached in ``--folder``) a 10-minute, 30 fps, 1920×1080 H.264 video: a textured
wall sliding past the camera (a fronto-parallel plane 50 mm away, the camera moving 0.1 mm a
frame along x, back and forth), seen through a round scope (black outside a circle) with
burnt-in static text (a patient-style header in the border, a clock in the picture). Then, each
in a child process whose peak RSS (``VmHWM``) it reports:

(a) ``stream``: all 18 000 frames through :func:`colonmatch.recon.frames.load_frames` with
    ``step=30`` (one frame a second kept, progressive, half size), which decodes every frame,
    detects the border and overlay mask and keeps the 600 processed frames;
(b) ``recon``: ``reconstruct`` on a 60-frame window (``--start-frame 300 --end-frame 360``) with
    the true poses of that window (the TUM file the benchmark writes).

and, for reference, the memory the old reader (every decoded frame in one list) would take,
computed from the frame size and count, not run. The target: peak RSS under 2 GB.

    .venv/bin/python benchmarks/bench_video_memory.py [--folder /tmp/colonmatch_bench_video]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

W, H, FPS, SECONDS = 1920, 1080, 30, 600
N_FRAMES = FPS * SECONDS
SPEED_PX = 2            # the wall slides 2 px a frame
PERIOD = 1500           # frames before it turns back
FX = 1000.0             # px; with the wall at Z_MM, SPEED_PX is 0.1 mm of camera motion a frame
Z_MM = 50.0
WINDOW = (300, 360)     # frames of (b)
BOUND_MB = 2048.0


def make_video(folder: Path) -> Path:
    """The cached test video (encoded by imageio-ffmpeg's ffmpeg, ultrafast)."""
    import cv2
    import imageio_ffmpeg

    video = folder / "video_1080p_10min.mp4"
    if video.is_file():
        return video
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    tex = rng.integers(0, 255, (H, W + SPEED_PX * PERIOD), dtype=np.uint8)
    tex = cv2.GaussianBlur(tex, (0, 0), 2.5)
    tex = cv2.normalize(tex, None, 30, 220, cv2.NORM_MINMAX)
    cv2.imwrite(str(folder / "texture.png"), cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR))
    overlay = np.zeros((H, W, 4), np.uint8)             # BGRA: alpha 255 where drawn
    yy, xx = np.mgrid[0:H, 0:W]
    outside = (xx - (W - 1) / 2) ** 2 + (yy - (H - 1) / 2) ** 2 > 560.0 ** 2
    overlay[outside] = (0, 0, 0, 255)
    for text, org, scale, level in (("PATIENT 0000  OLYMPUS CF-H190", (40, 70), 1.6, 255),
                                    ("12:34:56  2014-02-15", (40, 1030), 1.4, 255),
                                    ("x1.0  NBI off", (760, 980), 1.2, 200)):
        cv2.putText(overlay, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale,
                    (level, level, level, 255), 3, cv2.LINE_AA)
    cv2.imwrite(str(folder / "overlay.png"), overlay)
    x = f"{SPEED_PX}*abs(mod(n\\,{2 * PERIOD})-{PERIOD})"
    # Each image is decoded once and repeated by the loop filter (``-loop 1`` would decode
    # the 5000-px texture again for every frame: 5 frames a second).
    graph = (f"[0:v]format=gray,loop=loop=-1:size=1:start=0,setpts=N/{FPS}/TB,"
             f"crop={W}:{H}:{x}:0,format=yuv420p[bg];"
             f"[1:v]format=yuva420p,loop=loop=-1:size=1:start=0[fg];"
             f"[bg][fg]overlay=0:0:shortest=0:eof_action=repeat,format=yuv420p")
    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error",
           "-i", str(folder / "texture.png"), "-i", str(folder / "overlay.png"),
           "-filter_complex", graph, "-r", str(FPS),
           "-frames:v", str(N_FRAMES), "-c:v", "libx264", "-preset", "ultrafast", "-crf", "26",
           str(folder / "partial.mp4")]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    (folder / "partial.mp4").rename(video)
    print(f"encoded {video} ({video.stat().st_size / 1e6:.0f} MB) in "
          f"{time.perf_counter() - t0:.0f} s")
    return video


def write_inputs(folder: Path) -> tuple[Path, Path]:
    """intrinsics.json of the video and the TUM poses of the frames of WINDOW."""
    from colonmatch.io.intrinsics import Intrinsics, write_intrinsics
    from colonmatch.io.trajectory import write_tum

    k = Intrinsics(width=W, height=H, fx=FX, fy=FX, cx=(W - 1) / 2, cy=(H - 1) / 2)
    write_intrinsics(folder / "intrinsics.json", k)
    n = np.arange(*WINDOW)
    crop_x = SPEED_PX * np.abs(np.mod(n, 2 * PERIOD) - PERIOD)   # the crop's left edge
    T = np.tile(np.eye(4), (len(n), 1, 1))
    T[:, 0, 3] = crop_x * Z_MM / FX                 # the view moves with the crop, in mm
    write_tum(folder / "window_poses.txt", n / FPS, T)
    return folder / "intrinsics.json", folder / "window_poses.txt"


def peak_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text(encoding="utf-8").splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def child(task: str, folder: Path) -> None:
    """One measured task; prints one JSON line."""
    import dataclasses

    from colonmatch.io.intrinsics import read_intrinsics
    from colonmatch.recon import ReconSettings, SweepSettings, reconstruct
    from colonmatch.recon.frames import FrameSettings, load_frames

    video = folder / "video_1080p_10min.mp4"
    k = read_intrinsics(folder / "intrinsics.json")
    progressive = FrameSettings(upper_field=False, scale=(0.5, 0.5))
    t0 = time.perf_counter()
    if task == "stream":
        fr = load_frames(video, k, settings=dataclasses.replace(progressive, step=FPS))
        info = {"kept": len(fr), "first": int(fr.indices[0]), "last": int(fr.indices[-1]),
                "processed_mb": (fr.gray.nbytes + fr.invalid.nbytes) / 2**20,
                "mask": fr.mask.summary()}
    else:
        settings = ReconSettings(frames=dataclasses.replace(progressive, start=WINDOW[0],
                                                            end=WINDOW[1]),
                                 sweep=SweepSettings(n_views=8, n_planes=32, cost="zncc",
                                                     depth_range=(35.0, 70.0)),
                                 ref_stride=15)
        out = folder / "recon_window"
        res = reconstruct(video, k, out, poses=folder / "window_poses.txt", settings=settings,
                          overwrite=out.exists())
        depth = np.concatenate([d[np.isfinite(d)].ravel() for d in res.depth.values()])
        info = {"kept": len(res.T_world_cam), "points": len(res.cloud.points),
                "median_depth_mm": float(np.median(depth)), "true_depth_mm": Z_MM,
                "mask_fraction": res.mask.fraction}
    info.update(task=task, seconds=time.perf_counter() - t0, peak_rss_mb=peak_rss_mb())
    print(json.dumps(info))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--folder", type=Path, default=Path("/tmp/colonmatch_bench_video"))
    ap.add_argument("--child", choices=["stream", "recon"], help=argparse.SUPPRESS)
    ap.add_argument("--tasks", nargs="+", default=["stream", "recon"])
    args = ap.parse_args()
    if args.child:
        child(args.child, args.folder)
        return
    make_video(args.folder)
    write_inputs(args.folder)
    old_gb = N_FRAMES * W * H * 3 / 2**30
    print(f"old reader (every frame decoded into one list): {N_FRAMES} × {W}×{H}×3 B = "
          f"{old_gb:.0f} GB (computed, not run)")
    for task in args.tasks:
        run = subprocess.run([sys.executable, __file__, "--child", task, "--folder",
                              str(args.folder)], check=True, capture_output=True, text=True)
        info = json.loads(run.stdout.strip().splitlines()[-1])
        verdict = "under" if info["peak_rss_mb"] < BOUND_MB else "OVER"
        print(f"({task}) peak RSS {info['peak_rss_mb']:.0f} MB, {verdict} the "
              f"{BOUND_MB:.0f} MB bound, {info['seconds']:.0f} s: "
              + json.dumps({k: v for k, v in info.items()
                            if k not in ("task", "peak_rss_mb", "seconds")}))


if __name__ == "__main__":
    main()

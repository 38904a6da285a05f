"""`reconstruct`: frames → (tracking) → plane sweep per reference frame → fused cloud."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import open3d as o3d

from colonmatch.errors import InputError
from colonmatch.io.atomic import atomic_dir, check_output
from colonmatch.io.intrinsics import Intrinsics, read_intrinsics
from colonmatch.io.trajectory import read_tum, write_tum
from colonmatch.recon.frames import Frames, FrameSettings, load_frames
from colonmatch.recon.fusion import FusionSettings, fuse_depth_maps
from colonmatch.recon.planesweep import (
    DepthMap,
    Operands,
    SweepSettings,
    plane_sweep,
    sweep_operands,
)
from colonmatch.recon.record import ReconRecord, write_recon_record
from colonmatch.recon.tracking import (
    TrackingSettings,
    check_parallax,
    estimate_depth_range,
    track_camera,
)
from colonmatch.threads import one_blas_thread


@dataclasses.dataclass(frozen=True)
class ReconSettings:
    """All reconstruction settings; defaults are the paper's configuration, but for the cost.

    Attributes:
        ref_stride: a depth map every ``ref_stride`` frames.
        depth_margin: the estimated range is widened to near / m, far · m.
        seed: seeds every random step (RANSAC, outlier removal).
    """

    frames: FrameSettings = FrameSettings()
    tracking: TrackingSettings = TrackingSettings()
    # ZNCC, not the paper's variance (eq. 1-2): the scope's light moves with it, so brightness
    # changes between views and the variance fails (paper phantom: 0.26 vs 0.95 mm median).
    sweep: SweepSettings = SweepSettings(cost="zncc")
    fusion: FusionSettings = FusionSettings()
    ref_stride: int = 4
    depth_margin: float = 1.3
    seed: int = 0

    def __post_init__(self) -> None:
        from numbers import Integral

        def whole(v) -> bool:
            return isinstance(v, Integral) and not isinstance(v, bool)

        if not whole(self.ref_stride) or self.ref_stride < 1:
            raise InputError("--stride", f"must be a whole number >= 1 (a depth map every STRIDE "
                             f"frames), got {self.ref_stride!r}")
        if not whole(self.seed) or self.seed < 0:
            raise InputError("--seed", f"must be a whole number >= 0, got {self.seed!r}")
        if not 1.0 <= self.depth_margin < float("inf"):
            raise InputError("depth_margin", f"must be >= 1 (it widens the depth range), "
                             f"got {self.depth_margin!r}")


@dataclasses.dataclass(frozen=True)
class ReconResult:
    """Attributes:
        cloud: fused Open3D PointCloud (world frame of the poses, normals toward the cameras).
        T_world_cam: (N, 4, 4) poses of every frame (given or tracked).
        depth: reference frame index → (H, W) float32 depth (NaN = none).
        intrinsics: pinhole intrinsics of the processed frames.
        depth_range: (near, far) of the sweep.
        tracked: True when the poses come from monocular tracking (scale free).
        timings_s: seconds per stage.
        out_dir: where the files were written.
    """

    cloud: o3d.geometry.PointCloud
    T_world_cam: np.ndarray
    depth: dict[int, np.ndarray]
    intrinsics: Intrinsics
    depth_range: tuple[float, float]
    tracked: bool
    timings_s: dict[str, float]
    out_dir: Path


def reference_frames(n_frames: int, stride: int) -> list[int]:
    return list(range(0, n_frames, max(1, stride)))


def view_indices(ref: int, n_frames: int, n_views: int) -> list[int]:
    """The n_views − 1 frames nearest to ``ref`` (both sides, shifted at the ends)."""
    n_other = min(n_views - 1, n_frames - 1)
    lo = max(0, min(ref - n_other // 2, n_frames - 1 - n_other))
    return [i for i in range(lo, lo + n_other + 1) if i != ref][:n_other]


def _read_poses(poses, n_frames: int) -> tuple[np.ndarray, np.ndarray | None, str]:
    if isinstance(poses, (str, Path)):
        stamps, T = read_tum(poses)
        name = str(poses)
    else:
        T, stamps, name = np.asarray(poses, dtype=np.float64), None, "poses"
        if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError(name, f"expected finite (N, 4, 4) T_world_cam, got {T.shape}")
    if len(T) != n_frames:
        raise InputError(name, f"{len(T)} poses for {n_frames} frames")
    return T, stamps, name


def _named(given, other: str, folder: Path, absolute: bool) -> str:
    """An input path as reconstruction.json names it; ``other`` when it was not a path."""
    from colonmatch.io.paths import recorded_path

    if isinstance(given, (str, Path)):
        return recorded_path(given, folder, absolute=absolute)
    return str(other)


@one_blas_thread()         # the same bytes on any number of cores (colonmatch.threads)
def reconstruct(frames, intrinsics: Intrinsics | str | Path, out_dir: str | Path, *,
                poses: np.ndarray | str | Path | None = None,
                settings: ReconSettings = ReconSettings(), overwrite: bool = False,
                record_paths: bool = False, callback=None) -> ReconResult:
    """Dense reconstruction of a colonoscope sweep (Roth et al. 2014, Sec. 2.2).

    Args:
        frames: a video file, an image folder, (N, H, W[, 3]) uint8 frames or :class:`Frames`.
        intrinsics: of the full-resolution frames (or a JSON path).
        out_dir: receives cloud.ply, poses.txt, depth/NNNNNN.npy, reconstruction.json.
        poses: T_world_cam per frame, (N, 4, 4) or a TUM file; None = track the camera.
        record_paths: name the frames and the TUM file by absolute paths in
            reconstruction.json; by default as :mod:`colonmatch.io.paths` says (relative to
            ``out_dir``, or by name), since input paths often hold a patient's name.
        callback: called as ``callback(ref_index, DepthMap)`` after each depth map.

    Raises:
        InputError: bad frames, intrinsics, poses or output folder; nothing is written.
    """
    out_dir = Path(out_dir)
    inputs = (frames, intrinsics, poses)    # atomic_dir checks the paths among them
    check_output(out_dir, inputs=inputs, overwrite=overwrite)   # before the work, not after
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    k_full = intrinsics if isinstance(intrinsics, Intrinsics) else read_intrinsics(intrinsics)
    fr: Frames = load_frames(frames, k_full, settings=settings.frames)
    K = fr.intrinsics.K
    timings["frames"] = time.perf_counter() - t0

    # Poses: given (EM tracker, SLAM, ground truth) or tracked from the frames.
    t0 = time.perf_counter()
    points_world = None
    stamps = None
    if poses is None:
        tr = track_camera(fr, settings=settings.tracking, seed=settings.seed)
        T_world_cam, points_world = tr.T_world_cam, tr.points_world
    else:
        T_world_cam, stamps, pose_name = _read_poses(poses, len(fr))
        check_parallax(T_world_cam, source=pose_name)
    timings["tracking"] = time.perf_counter() - t0

    refs = reference_frames(len(fr), settings.ref_stride)
    if settings.sweep.depth_range is not None:
        depth_range = settings.sweep.depth_range
    else:
        near, far = estimate_depth_range(fr, T_world_cam, refs, points_world=points_world,
                                         seed=settings.seed)
        depth_range = (near / settings.depth_margin, far * settings.depth_margin)

    # One plane sweep per reference frame with its neighbouring views.
    t0 = time.perf_counter()
    depth: dict[int, np.ndarray] = {}
    # Each frame's cost operands (ZNCC: its local normalisation) are made once, not once per
    # depth map it takes part in (a tenth of a sweep's time at 32 views).
    operands: dict[int, Operands] = {}

    def operands_of(i: int) -> Operands:
        if i not in operands:
            operands[i] = sweep_operands(fr.gray[i], settings.sweep.cost, settings.sweep.window)
        return operands[i]
    for r in refs:
        views = view_indices(r, len(fr), settings.sweep.n_views)
        T_view_ref = np.stack([np.linalg.inv(T_world_cam[v]) @ T_world_cam[r] for v in views])
        dm: DepthMap = plane_sweep(fr.gray[r], [operands_of(v) for v in views], K, T_view_ref,
                                   settings=settings.sweep, depth_range=depth_range,
                                   ref_mask=fr.specular[r], ref_operands=operands_of(r))
        depth[r] = dm.depth
        if callback is not None:
            callback(r, dm)
    timings["plane_sweep"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    fused = fuse_depth_maps([depth[r] for r in refs], T_world_cam[refs], K,
                            settings=settings.fusion, seed=settings.seed)
    timings["fusion"] = time.perf_counter() - t0
    if len(fused.cloud.points) == 0:
        raise InputError(fr.source, "no pixel passed the depth checks: nothing to reconstruct "
                         "(too little texture, motion or overlap)")

    with atomic_dir(out_dir, overwrite=overwrite, inputs=inputs, command="reconstruct") as tmp:
        o3d.io.write_point_cloud(str(tmp / "cloud.ply"), fused.cloud)
        write_tum(tmp / "poses.txt", stamps if stamps is not None
                  else np.arange(len(fr), dtype=float), T_world_cam)
        (tmp / "depth").mkdir()
        for r, d in depth.items():
            np.save(tmp / "depth" / f"{r:06d}.npy", d.astype(np.float32))
        # Named from out_dir, not tmp (tmp lies beside it: the same ".." away); run_case's
        # out_dir is its own tmp/recon, which lies as far from the case as result/recon.
        write_recon_record(tmp, ReconRecord(
            source=_named(frames, fr.source, out_dir, record_paths), intrinsics=fr.intrinsics,
            poses="tracked" if poses is None else _named(poses, "given", out_dir, record_paths),
            depth_range=tuple(depth_range), reference_frames=tuple(refs),
            n_points=len(fused.cloud.points), voxel_size=fused.voxel_size,
            settings=json.loads(json.dumps(dataclasses.asdict(settings), default=str)),
            timings_s=timings))
    return ReconResult(cloud=fused.cloud, T_world_cam=T_world_cam, depth=depth,
                       intrinsics=fr.intrinsics, depth_range=tuple(depth_range),
                       tracked=poses is None, timings_s=timings, out_dir=out_dir)

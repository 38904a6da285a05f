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
from colonmatch.io.poses import FramePoses, PoseSource, poses_for_frames
from colonmatch.io.trajectory import write_tum
from colonmatch.recon.frames import FrameMask, Frames, FrameSettings, load_frames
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
        times_s: (N,) video time of each frame, seconds (NaN without a clock: a folder).
        frame_indices: (N,) index of each frame in its source (video, folder or array).
        mask: the static mask of the border and overlay (None when frames came prepared).
        metric: True when the poses were given in mm (a TUM file, arrays); False when
            tracked or from a COLMAP model (free scale).
    """

    cloud: o3d.geometry.PointCloud
    T_world_cam: np.ndarray
    depth: dict[int, np.ndarray]
    intrinsics: Intrinsics
    depth_range: tuple[float, float]
    tracked: bool
    timings_s: dict[str, float]
    out_dir: Path
    times_s: np.ndarray | None = None
    frame_indices: np.ndarray | None = None
    mask: FrameMask | None = None
    metric: bool = False


def reference_frames(n_frames: int, stride: int) -> list[int]:
    return list(range(0, n_frames, max(1, stride)))


def view_indices(ref: int, n_frames: int, n_views: int) -> list[int]:
    """The n_views − 1 frames nearest to ``ref`` (both sides, shifted at the ends)."""
    n_other = min(n_views - 1, n_frames - 1)
    lo = max(0, min(ref - n_other // 2, n_frames - 1 - n_other))
    return [i for i in range(lo, lo + n_other + 1) if i != ref][:n_other]


def _given_poses(poses, fr: Frames) -> FramePoses:
    """One pose per kept frame: arrays as given, a TUM file or COLMAP model resolved to the
    frames' times (:func:`colonmatch.io.poses.poses_for_frames`)."""
    if isinstance(poses, (str, Path, PoseSource)):
        return poses_for_frames(poses, fr.times_s if fr.has_clock else None, n_frames=len(fr),
                                frame_indices=fr.indices)
    T = np.asarray(poses, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError("poses", f"expected finite (N, 4, 4) T_world_cam, got {T.shape}")
    if len(T) != len(fr):
        raise InputError("poses", f"{len(T)} poses for {len(fr)} frames")
    return FramePoses(T_world_cam=T, times_s=_frame_stamps(fr), max_interp_gap_s=0.0,
                      source="given", how="one per frame", metric=True, format="tum")


def _pose_summary(given: FramePoses | None) -> dict:
    """reconstruction.json's "pose_input": how the given poses met the frames."""
    if given is None:
        return {"how": "tracked", "metric": False}
    gap = given.max_interp_gap_s
    return {"how": given.how, "format": given.format, "metric": given.metric,
            "max_interp_gap_s": round(float(gap), 6) if np.isfinite(gap) else None,
            "filled_frames": [int(i) for i in given.filled_frames]}


def _named(given, other: str, folder: Path, absolute: bool) -> str:
    """An input path as reconstruction.json names it; ``other`` when it was not a path."""
    from colonmatch.io.paths import recorded_path

    if isinstance(given, (str, Path)):
        return recorded_path(given, folder, absolute=absolute)
    return str(other)


def _frame_stamps(fr: Frames) -> np.ndarray:
    """poses.txt timestamps: the video times, or the frame indices where there is no clock."""
    return fr.times_s.copy() if fr.has_clock else fr.indices.astype(np.float64)


def _write_mask_png(path: Path, invalid: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), np.where(invalid, 0, 255).astype(np.uint8)):
        raise OSError(f"{path}: could not write the mask")


def _frames_summary(fr: Frames, asked: FrameSettings) -> dict:
    """reconstruction.json's "frames": the selection and the scan that were used."""
    def time(t: float) -> float | None:
        return round(float(t), 6) if np.isfinite(t) else None

    scan = None if fr.settings is None else (
        "interlaced" if fr.settings.upper_field else "progressive")
    return {"n": len(fr), "first_index": int(fr.indices[0]), "last_index": int(fr.indices[-1]),
            "first_time_s": time(fr.times_s[0]), "last_time_s": time(fr.times_s[-1]),
            "scan": scan, "scan_detected": asked.upper_field is None and scan is not None,
            "size": [fr.intrinsics.width, fr.intrinsics.height]}


def _mask_summary(mask: FrameMask | None, folder: Path, absolute: bool) -> dict:
    """reconstruction.json's "mask": how the static mask was made and what it covers."""
    if mask is None:
        return {"method": "given frames"}
    d = mask.summary()
    if mask.file is not None:
        d["file"] = _named(mask.file, "mask", folder, absolute)
    d["png"] = "mask.png" if mask.invalid.any() else None
    return d


@one_blas_thread()         # the same bytes on any number of cores (colonmatch.threads)
def reconstruct(frames, intrinsics: Intrinsics | str | Path, out_dir: str | Path, *,
                poses: np.ndarray | str | Path | None = None, mask: str | Path | None = None,
                settings: ReconSettings = ReconSettings(), overwrite: bool = False,
                record_paths: bool = False, callback=None, progress: bool = True) -> ReconResult:
    """Dense reconstruction of a colonoscope sweep (Roth et al. 2014, Sec. 2.2).

    Args:
        frames: a video file, an image folder, (N, H, W[, 3]) uint8 frames or :class:`Frames`.
        intrinsics: of the full-resolution frames (or a JSON path).
        out_dir: receives cloud.ply, poses.txt, depth/NNNNNN.npy, reconstruction.json (and
            mask.png). poses.txt is stamped with the given TUM file's timestamps, else the
            frames' video times (seconds), else (image folder, arrays) their frame indices.
        poses: T_world_cam per frame (N, 4, 4); a TUM file or COLMAP model, or a
            :class:`colonmatch.io.poses.PoseSource` (units, hand-eye transform, clock offset,
            maximum gap), resolved to the kept frames' times (interpolated when the file has
            its own rate); None = track the camera.
        mask: an image, white = valid, black = masked (the scope's border, overlay text), of
            the full-resolution or the processed frames; None = detect them
            (``settings.frames.detect_mask``). Written as mask.png when it masks anything.
        record_paths: name the frames and the TUM file by absolute paths in
            reconstruction.json; by default as :mod:`colonmatch.io.paths` says (relative to
            ``out_dir``, or by name), since input paths often hold a patient's name.
        callback: called as ``callback(ref_index, DepthMap)`` after each depth map.
        progress: a progress bar (frames, poses, each depth map, fusion) on stderr when it is
            a terminal (how, not what: the results do not depend on it).

    Raises:
        InputError: bad frames, intrinsics, poses or output folder; nothing is written.
    """
    out_dir = Path(out_dir)
    # atomic_dir checks the paths among them
    inputs = (frames, intrinsics, poses.path if isinstance(poses, PoseSource) else poses, mask)
    check_output(out_dir, inputs=inputs, overwrite=overwrite)   # before the work, not after
    from tqdm import tqdm

    timings: dict[str, float] = {}
    # On a terminal only (disable=None), as `ctc`: in a log or a pipe its frames would bury the
    # one line a bad input ends with.
    bar = tqdm(total=3, desc="reconstruct", unit="step", disable=None if progress else True,
               leave=False, mininterval=0.5)
    try:
        return _reconstruct(frames, intrinsics, out_dir, poses=poses, mask=mask,
                            settings=settings, overwrite=overwrite, record_paths=record_paths,
                            callback=callback, inputs=inputs, timings=timings, bar=bar)
    finally:
        bar.close()


def _reconstruct(frames, intrinsics, out_dir: Path, *, poses, mask, settings: ReconSettings,
                 overwrite: bool, record_paths: bool, callback, inputs, timings: dict,
                 bar) -> ReconResult:
    bar.set_postfix_str("frames")
    t0 = time.perf_counter()
    k_full = intrinsics if isinstance(intrinsics, Intrinsics) else read_intrinsics(intrinsics)
    # Streamed: only the selected frames (settings.frames start/end/step) are kept, processed.
    fr: Frames = load_frames(frames, k_full, settings=settings.frames, mask=mask)
    K = fr.intrinsics.K
    timings["frames"] = time.perf_counter() - t0
    bar.update()
    bar.set_postfix_str("poses")

    # Poses: given (EM tracker, SLAM, ground truth) or tracked from the frames.
    t0 = time.perf_counter()
    points_world = None
    given: FramePoses | None = None
    if poses is None:
        tr = track_camera(fr, settings=settings.tracking, seed=settings.seed)
        T_world_cam, points_world = tr.T_world_cam, tr.points_world
    else:
        given = _given_poses(poses, fr)
        T_world_cam = given.T_world_cam
        check_parallax(T_world_cam, source=given.source)
    timings["tracking"] = time.perf_counter() - t0
    bar.update()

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
    bar.total += len(refs)
    bar.set_postfix_str("plane sweep")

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
        bar.update()
        if callback is not None:
            callback(r, dm)
    timings["plane_sweep"] = time.perf_counter() - t0

    bar.set_postfix_str("fusion")
    t0 = time.perf_counter()
    fused = fuse_depth_maps([depth[r] for r in refs], T_world_cam[refs], K,
                            settings=settings.fusion, seed=settings.seed)
    timings["fusion"] = time.perf_counter() - t0
    bar.update()
    if len(fused.cloud.points) == 0:
        raise InputError(fr.source, "no pixel passed the depth checks: nothing to reconstruct "
                         "(too little texture, motion or overlap)")

    # The settings as run: the scan and scale that auto settings resolved to.
    resolved = (dataclasses.replace(settings, frames=fr.settings) if fr.settings is not None
                else settings)
    with atomic_dir(out_dir, overwrite=overwrite, inputs=inputs, command="reconstruct") as tmp:
        o3d.io.write_point_cloud(str(tmp / "cloud.ply"), fused.cloud)
        write_tum(tmp / "poses.txt", _frame_stamps(fr) if given is None else given.times_s,
                  T_world_cam)
        if fr.mask is not None and fr.mask.invalid.any():
            _write_mask_png(tmp / "mask.png", fr.mask.invalid)
        (tmp / "depth").mkdir()
        for r, d in depth.items():
            np.save(tmp / "depth" / f"{r:06d}.npy", d.astype(np.float32))
        # Named from out_dir, not tmp (tmp lies beside it: the same ".." away); run_case's
        # out_dir is its own tmp/recon, which lies as far from the case as result/recon.
        write_recon_record(tmp, ReconRecord(
            source=_named(frames, fr.source, out_dir, record_paths), intrinsics=fr.intrinsics,
            poses="tracked" if poses is None else _named(
                poses.path if isinstance(poses, PoseSource) else poses, "given", out_dir,
                record_paths),
            depth_range=tuple(depth_range), reference_frames=tuple(refs),
            n_points=len(fused.cloud.points), voxel_size=fused.voxel_size,
            settings=json.loads(json.dumps(dataclasses.asdict(resolved), default=str)),
            timings_s=timings, frames=_frames_summary(fr, settings.frames),
            mask=_mask_summary(fr.mask, out_dir, record_paths),
            pose_input=_pose_summary(given)))
    return ReconResult(cloud=fused.cloud, T_world_cam=T_world_cam, depth=depth,
                       intrinsics=fr.intrinsics, depth_range=tuple(depth_range),
                       tracked=poses is None, timings_s=timings, out_dir=out_dir,
                       times_s=fr.times_s, frame_indices=fr.indices, mask=fr.mask,
                       metric=given is not None and given.metric)

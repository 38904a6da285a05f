"""`reconstruct`: frames → (tracking) → plane sweep per reference frame → fused cloud.

:func:`reconstruct` checks the output, then runs the steps in :func:`_reconstruct`; the
stateful stages come from their factories (:mod:`colonmatch.recon.stages`) and what was done
is written to reconstruction.json (:mod:`colonmatch.recon.record`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from pathlib import Path

import numpy as np
import open3d as o3d

from colonmatch.errors import InputError
from colonmatch.io.atomic import atomic_dir, check_output
from colonmatch.io.colmap import check_model_camera
from colonmatch.io.intrinsics import Intrinsics, read_intrinsics
from colonmatch.io.ply import write_cloud
from colonmatch.io.pose_checks import check_depth_scale
from colonmatch.io.poses import FramePoses, PoseSource, poses_for_frames
from colonmatch.io.trajectory import write_tum
from colonmatch.recon.frames import Frames, load_frames
from colonmatch.recon.fusion import FusionResult, fuse_depth_maps
from colonmatch.recon.record import (
    FramesRecord,
    MaskRecord,
    PoseInputRecord,
    ReconRecord,
    write_recon_record,
)
from colonmatch.recon.scope_mask import FrameMask
from colonmatch.recon.settings import ReconSettings
from colonmatch.recon.stages import DepthEstimator, get_depth_estimator, get_tracker
from colonmatch.recon.tracking import check_parallax, estimate_depth_range
from colonmatch.threads import one_blas_thread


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
    # Frames: streamed, only the selection (settings.frames start/end/step) kept, processed.
    with _step("frames", timings, bar):
        k_full = intrinsics if isinstance(intrinsics, Intrinsics) else read_intrinsics(intrinsics)
        fr: Frames = load_frames(frames, k_full, settings=settings.frames, mask=mask)
        _check_mask(fr, mask)
    # Poses: given (EM tracker, SLAM, ground truth) or tracked from the frames.
    with _step("tracking", timings, bar, label="poses"):
        T_world_cam, points_world, given = _camera_poses(poses, fr, settings)
        if given is not None and given.intrinsics is not None:     # a COLMAP model's camera
            check_model_camera(given.intrinsics, k_full, source=given.source,
                               intrinsics=intrinsics if isinstance(intrinsics, (str, Path))
                               else "the intrinsics given")
    # The sweep's depth range: as set, or from the track points the reference cameras see.
    refs = reference_frames(len(fr), settings.ref_stride)
    depth_range = _depth_range(fr, T_world_cam, refs, points_world, settings)
    if isinstance(poses, (str, Path, PoseSource)) and given.metric \
            and settings.sweep.depth_range is None:
        # A trajectory file in mm, as read: its unit is checked against what the scope sees.
        check_depth_scale(depth_range, source=given.source, units=poses.units
                          if isinstance(poses, PoseSource) else "mm")
    # One depth map per reference frame, from its neighbouring views.
    bar.total += len(refs)
    with _step("plane_sweep", timings, bar, label="plane sweep", update=False):
        depth = _depth_maps(get_depth_estimator(settings), fr, T_world_cam, refs, depth_range,
                            bar=bar, callback=callback)
    # Fusion: the depth maps that agree with their neighbours, as one cloud.
    with _step("fusion", timings, bar):
        fused = fuse_depth_maps([depth[r] for r in refs], T_world_cam[refs], fr.intrinsics.K,
                                settings=settings.fusion, seed=settings.seed)
    if len(fused.cloud.points) == 0:
        raise InputError(fr.source, "no pixel passed the depth checks: nothing to reconstruct "
                         "(too little texture, motion or overlap)")
    # The files, all or none, and the record of what was done (the settings as run).
    record = _record(frames, poses, fr, given, refs, depth_range, fused, settings, timings,
                     out_dir=out_dir, record_paths=record_paths)
    with atomic_dir(out_dir, overwrite=overwrite, inputs=inputs, command="reconstruct") as tmp:
        _write_outputs(tmp, fused, fr, given, T_world_cam, depth, record)
    return ReconResult(cloud=fused.cloud, T_world_cam=T_world_cam, depth=depth,
                       intrinsics=fr.intrinsics, depth_range=tuple(depth_range),
                       tracked=poses is None, timings_s=timings, out_dir=out_dir,
                       times_s=fr.times_s, frame_indices=fr.indices, mask=fr.mask,
                       metric=given is not None and given.metric)


@contextlib.contextmanager
def _step(name: str, timings: dict, bar, *, label: str | None = None, update: bool = True):
    """Time a step into ``timings[name]``, with its label on the progress bar."""
    bar.set_postfix_str(label or name)
    t0 = time.perf_counter()
    yield
    timings[name] = time.perf_counter() - t0
    if update:
        bar.update()


# A mask image must leave this share of the frame to reconstruct from: less is an empty or
# inverted mask (white = valid), not a scope's border.
MIN_MASK_VALID = 0.05


def _check_mask(fr: Frames, mask) -> None:
    """A given mask image must leave :data:`MIN_MASK_VALID` of the pixels valid."""
    if mask is None or fr.mask is None or fr.mask.method != "file":
        return
    valid = 1.0 - fr.mask.fraction
    if valid < MIN_MASK_VALID:
        raise InputError(mask, f"the mask leaves {100 * valid:.1f} % of the frame valid, less "
                         f"than {100 * MIN_MASK_VALID:g} %: white is valid, black masked (an "
                         "empty or inverted mask?)")


def reference_frames(n_frames: int, stride: int) -> list[int]:
    return list(range(0, n_frames, max(1, stride)))


def _camera_poses(poses, fr: Frames, settings: ReconSettings
                  ) -> tuple[np.ndarray, np.ndarray | None, FramePoses | None]:
    """(T_world_cam (N, 4, 4), the tracked points (M, 3) or None, the given poses or None)."""
    if poses is None:
        tracked = get_tracker(settings).track(fr)
        return tracked.T_world_cam, tracked.points_world, None
    given = _given_poses(poses, fr)
    check_parallax(given.T_world_cam, source=given.source)
    return given.T_world_cam, None, given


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


def _depth_range(fr: Frames, T_world_cam: np.ndarray, refs: list[int],
                 points_world: np.ndarray | None, settings: ReconSettings) -> tuple[float, float]:
    """The settings' range, else the track points' (near, far) widened by ``depth_margin``."""
    if settings.sweep.depth_range is not None:
        return settings.sweep.depth_range
    near, far = estimate_depth_range(fr, T_world_cam, refs, points_world=points_world,
                                     seed=settings.seed)
    return (near / settings.depth_margin, far * settings.depth_margin)


def _depth_maps(estimator: DepthEstimator, fr: Frames, T_world_cam: np.ndarray,
                refs: list[int], depth_range: tuple[float, float], *, bar,
                callback) -> dict[int, np.ndarray]:
    """Reference frame index → (H, W) float32 depth (NaN = none), in ``refs`` order."""
    depth: dict[int, np.ndarray] = {}
    for r in refs:
        dm = estimator.depth_map(fr, r, T_world_cam, depth_range)
        depth[r] = dm.depth
        bar.update()
        if callback is not None:
            callback(r, dm)
    return depth


def _record(frames, poses, fr: Frames, given: FramePoses | None, refs: list[int],
            depth_range, fused: FusionResult, settings: ReconSettings, timings: dict, *,
            out_dir: Path, record_paths: bool) -> ReconRecord:
    """What reconstruction.json says. Paths are named from out_dir, not from the temporary
    folder (it lies beside out_dir: the same ".." away); run_case's out_dir is its own
    tmp/recon, which lies as far from the case as result/recon."""
    # The settings as run: the scan and scale that auto settings resolved to.
    resolved = (dataclasses.replace(settings, frames=fr.settings) if fr.settings is not None
                else settings)
    mask_file = None if fr.mask is None or fr.mask.file is None else _named(
        fr.mask.file, "mask", out_dir, record_paths)
    return ReconRecord(
        source=_named(frames, fr.source, out_dir, record_paths), intrinsics=fr.intrinsics,
        poses="tracked" if poses is None else _named(
            poses.path if isinstance(poses, PoseSource) else poses, "given", out_dir,
            record_paths),
        depth_range=tuple(depth_range), reference_frames=tuple(refs),
        n_points=len(fused.cloud.points), voxel_size=fused.voxel_size, settings=resolved,
        timings_s=timings, frames=FramesRecord.of(fr, settings.frames),
        mask=MaskRecord.of(fr.mask, file=mask_file), pose_input=PoseInputRecord.of(given))


def _write_outputs(folder: Path, fused: FusionResult, fr: Frames, given: FramePoses | None,
                   T_world_cam: np.ndarray, depth: dict[int, np.ndarray],
                   record: ReconRecord) -> None:
    """cloud.ply, poses.txt, mask.png (when it masks anything), depth/, reconstruction.json."""
    write_cloud(folder / "cloud.ply", fused.cloud)
    write_tum(folder / "poses.txt", _frame_stamps(fr) if given is None else given.times_s,
              T_world_cam)
    if fr.mask is not None and fr.mask.invalid.any():
        _write_mask_png(folder / "mask.png", fr.mask.invalid)
    (folder / "depth").mkdir()
    for r, d in depth.items():
        np.save(folder / "depth" / f"{r:06d}.npy", d.astype(np.float32))
    write_recon_record(folder, record)

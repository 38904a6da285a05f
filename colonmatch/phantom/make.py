"""``make_phantom``: one call writes a whole case folder (docs/formats.md)."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from colonmatch.io.atomic import atomic_dir
from colonmatch.io.intrinsics import Intrinsics, write_intrinsics
from colonmatch.io.trajectory import write_tum
from colonmatch.phantom.geometry import Colon, make_colon, make_mesh
from colonmatch.phantom.render import PaintedWall, wall_renderer
from colonmatch.phantom.settings import PhantomSettings, preset_settings
from colonmatch.phantom.sweep import polyp_frame, sweep_poses, target_fold
from colonmatch.phantom.texture import make_texture
from colonmatch.render.scope import LightSettings, ScopeRenderer, auto_gain, expose, vignette


@dataclasses.dataclass(frozen=True)
class PhantomResult:
    out_dir: Path
    settings: PhantomSettings
    n_frames: int
    time_s: float
    size_bytes: int


def camera_intrinsics(settings: PhantomSettings) -> Intrinsics:
    W, H = settings.width, settings.height
    half = np.radians(settings.hfov_deg) / 2
    if settings.camera_model == "fisheye":
        f = (W / 2) / half                        # equidistant: r = f θ
        return Intrinsics(W, H, f, f, (W - 1) / 2, (H - 1) / 2, "fisheye", (-0.01, 0.002, 0.0, 0.0))
    f = (W / 2) / np.tan(half)
    return Intrinsics(W, H, f, f, (W - 1) / 2, (H - 1) / 2, "pinhole", ())


def make_phantom(out_dir: str | Path, *, seed: int = 0, preset: str = "paper", overwrite: bool = False,
                 progress: bool = True, **overrides) -> PhantomResult:
    """Generate a phantom case folder: CT, printed wall, painted-wall video, ground truth.

    Args:
        out_dir: the case folder to create (must not exist or be empty unless ``overwrite``).
        seed: every random draw follows from it; the same seed gives the same bytes.
        preset: ``paper`` (the paper's 250 mm transverse colon, 8 and 15 mm polyps, sweep
            around the 15 mm one, 1920×540 interlaced) or ``random``.
        **overrides: any :class:`PhantomSettings` field, e.g. ``width=480, height=136,
            n_frames=12`` for small test cases, ``write_dicom=True``.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    settings = preset_settings(preset, seed, **overrides)
    _check(settings)
    colon = make_colon(settings)
    mesh = make_mesh(colon)
    with atomic_dir(out_dir, overwrite=overwrite, command="phantom") as tmp:
        bar = tqdm(total=0, desc="phantom", unit="step", disable=not progress, leave=False)
        ct_truth = _write_ct(tmp, colon, settings, bar)
        _write_stl(tmp / "phantom.stl", mesh)
        K = camera_intrinsics(settings)
        write_intrinsics(tmp / "intrinsics.json", K)
        visible = _write_video(tmp, colon, mesh, settings, K, bar)
        _write_truth(tmp, colon, settings, K, visible, ct_truth)
        (tmp / "phantom.json").write_text(json.dumps(dataclasses.asdict(settings), indent=2) + "\n", encoding="utf-8")
        bar.close()
    out_dir = Path(out_dir)
    size = sum(p.stat().st_size for p in out_dir.rglob("*") if p.is_file())
    return PhantomResult(out_dir, settings, settings.n_frames, time.perf_counter() - t0, size)


def _check(s: PhantomSettings) -> None:
    from colonmatch.errors import InputError

    if s.width < 32 or s.height < 16 or s.width % 2 or s.height % 2:
        raise InputError("--size", f"frame size {s.width}x{s.height} must be even and at least 32x16")
    if s.n_frames < 2:
        raise InputError("--frames", f"a sweep needs at least 2 frames, got {s.n_frames}")
    if not 60.0 <= s.hfov_deg <= 170.0:
        raise InputError("--hfov", f"field of view {s.hfov_deg}° outside 60–170°")
    if not 100.0 <= s.length_mm <= 500.0:
        raise InputError("length_mm", f"{s.length_mm} mm outside 100–500 mm")
    if not 0 <= s.target_polyp < len(s.polyp_diameters_mm):
        raise InputError("target_polyp", f"index {s.target_polyp} but {len(s.polyp_diameters_mm)} polyps")


def _write_ct(tmp: Path, colon: Colon, settings: PhantomSettings, bar):
    from colonmatch.io.ct import write_ct, write_dicom_series
    from colonmatch.phantom.ct import make_ct

    bar.set_description("phantom: CT")
    bar.total += 1
    ct, truth = make_ct(colon, settings)
    bar.update(1)
    write_ct(tmp / "ct.nii.gz", ct)
    if settings.write_dicom:
        write_dicom_series(tmp / "ct_dicom", ct, series_uid_seed=settings.seed)
    return truth


def _write_stl(path: Path, mesh) -> None:
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices_mm),
                                  o3d.utility.Vector3iVector(mesh.triangles))
    m.compute_triangle_normals()
    if not o3d.io.write_triangle_mesh(str(path), m, write_ascii=False):
        raise OSError(f"{path}: could not write STL")


def field_rows(settings: PhantomSettings) -> tuple[np.ndarray, np.ndarray | None]:
    if settings.interlaced:
        return np.arange(0, settings.height, 2), np.arange(1, settings.height, 2)
    return np.arange(settings.height), None


def _write_video(tmp: Path, colon: Colon, mesh, settings: PhantomSettings, K: Intrinsics, bar):
    from colonmatch.io.video import h264_writer

    texture = make_texture(colon.length_mm, float(colon.radius_knots_mm.mean()), settings.seed)
    light = LightSettings()
    renderer = wall_renderer(mesh, light)
    paint = PaintedWall(mesh, texture)
    rng = np.random.default_rng([settings.seed, 41])
    times = np.arange(settings.n_frames) / settings.fps
    poses = sweep_poses(colon, settings, times)
    poses_late = sweep_poses(colon, settings, times + 0.5 / settings.fps)
    write_tum(tmp / "trajectory_gt.txt", times, poses)
    (tmp / "depth_gt").mkdir()
    upper, lower = field_rows(settings)
    vign_u = vignette(K, light.vignetting, upper)
    vign_l = None if lower is None else vignette(K, light.vignetting, lower)
    writer = h264_writer(tmp / "video.mp4", (settings.width, settings.height), settings.fps)
    apexes = [polyp_frame(colon, i)[1] for i in range(len(colon.polyps))]
    visible: list[list[int]] = [[] for _ in apexes]
    gain = None
    bar.set_description("phantom: video")
    bar.total += settings.n_frames
    frame = np.zeros((settings.height, settings.width, 3), np.float32)
    from concurrent.futures import ThreadPoolExecutor

    # The two fields render in two threads: Open3D and numpy release the GIL in the heavy parts.
    pool = ThreadPoolExecutor(2)
    for k in range(settings.n_frames):
        job_u = pool.submit(renderer.render, poses[k], K, paint, rows=upper)
        job_l = None if lower is None else pool.submit(renderer.render, poses_late[k], K, paint,
                                                       rows=lower)
        upper_image = job_u.result()
        frame[upper] = upper_image.radiance * vign_u[..., None]
        if job_l is not None:
            frame[lower] = job_l.result().radiance * vign_l[..., None]
        # Automatic gain: aims the median brightness, smoothed over time like a scope's AGC.
        g = auto_gain(frame, light)
        gain = g if gain is None else 0.75 * gain + 0.25 * g
        writer.send(np.ascontiguousarray(expose(frame, gain, light, rng)))
        np.save(tmp / "depth_gt" / f"{k:06d}.npy", upper_image.depth_mm.astype(np.float32))
        for i, a in enumerate(apexes):
            if _sees(renderer, poses[k], K, a):
                visible[i].append(k)
        bar.update(1)
    writer.close()
    pool.shutdown()
    return visible


def _sees(renderer: ScopeRenderer, T_world_cam: np.ndarray, K: Intrinsics, point: np.ndarray) -> bool:
    """The point projects into the image (5 % margin) and nothing occludes it."""
    import cv2

    T_cam_world = np.linalg.inv(T_world_cam)
    p_cam = T_cam_world[:3, :3] @ point + T_cam_world[:3, 3]
    if p_cam[2] <= 1.0:
        return False
    if K.model == "fisheye":
        uv = cv2.fisheye.projectPoints(p_cam.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K.K,
                                       np.asarray(K.dist, float))[0].reshape(2)
    else:
        uv = K.K[:2, :2] @ (p_cam[:2] / p_cam[2]) + np.array([K.cx, K.cy])
    mu, mv = 0.05 * K.width, 0.05 * K.height
    if not (mu <= uv[0] <= K.width - mu and mv <= uv[1] <= K.height - mv):
        return False
    eye = T_world_cam[:3, 3]
    t = renderer.mesh.cast_rays(eye[None], (point - eye)[None])["t_hit"][0]
    return bool(t > 0.995 - 0.3 / np.linalg.norm(point - eye))


def _write_truth(tmp: Path, colon: Colon, settings: PhantomSettings, K: Intrinsics, visible,
                 ct) -> None:
    polyps = []
    for i, p in enumerate(colon.polyps):
        base, apex, n, _ = polyp_frame(colon, i)
        polyps.append({
            "id": i + 1, "diameter_mm": p.diameter_mm, "height_mm": round(p.height_mm, 4), "kind": p.kind,
            "base_center": base.round(4).tolist(), "apex": apex.round(4).tolist(),
            "normal": n.round(6).tolist(), "s_mm": round(p.s_mm, 4),
            "theta_deg": round(float(np.degrees(p.theta_rad)), 4), "frames_visible": visible[i],
        })
    folds = []
    for j, f in enumerate(colon.folds):
        folds.append({"id": j + 1, "s_mm": round(f.s_mm, 4), "theta_deg": round(float(np.degrees(f.theta_rad)) % 360, 4),
                      "height_mm": round(f.height_mm, 4),
                      "center": colon.wall_point(f.s_mm, f.theta_rad).round(4).tolist()})
    cl = colon.centerline
    s1 = np.arange(0.0, colon.length_mm + 1e-9, 1.0)
    cl1 = np.stack([np.interp(s1, cl.s_mm, cl.points_mm[:, k]) for k in range(3)], -1)
    truth = {
        "preset": settings.preset, "seed": settings.seed, "units": "mm", "frame": "CT physical (LPS)",
        "length_mm": round(colon.length_mm, 4),
        "polyps": polyps, "folds": folds,
        "target_polyp_id": settings.target_polyp + 1 if settings.sweep_target == "polyp" else None,
        "target_fold_id": target_fold(colon) + 1 if settings.sweep_target == "fold" else None,
        "video": {"file": "video.mp4", "width": settings.width, "height": settings.height,
                  "fps": settings.fps, "n_frames": settings.n_frames, "interlaced": settings.interlaced,
                  "depth_gt": "upper field" if settings.interlaced else "full frame",
                  "camera_model": K.model},
        "ct": {"air_hu": ct.air_hu, "wall_hu": ct.wall_hu, "fat_hu": ct.fat_hu, "noise_hu": ct.noise_hu,
               "blur_mm": ct.blur_mm, "gas_pocket_center": [round(v, 4) for v in ct.gas_pocket_center_mm],
               "gas_pocket_radius_mm": ct.gas_pocket_radius_mm},
        "centerline_mm": cl1.round(4).tolist(),
    }
    (tmp / "truth.json").write_text(json.dumps(truth, indent=1) + "\n", encoding="utf-8")

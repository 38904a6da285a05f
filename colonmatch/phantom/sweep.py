"""The scope's sweep: the tip rocking around the target polyp, viewing it from the side."""

from __future__ import annotations

import numpy as np

from colonmatch.phantom.geometry import Colon
from colonmatch.phantom.settings import PhantomSettings
from colonmatch.transforms import look_at


def polyp_frame(colon: Colon, index: int):
    """Base centre, apex, unit wall normal (into the lumen) and unit tangent along the colon."""
    p = colon.polyps[index]
    base = colon.wall_point(p.s_mm, p.theta_rad, with_polyps=False)
    apex = colon.wall_point(p.s_mm, p.theta_rad)
    n = -colon.radial_direction(p.s_mm, p.theta_rad)
    _, T, _, _ = colon.frame_at(p.s_mm)
    T = T - np.dot(T, n) * n
    return base, apex, n, T / np.linalg.norm(T)


def fold_frame(colon: Colon, index: int):
    """Ridge centre of fold ``index`` (as the polyp frame: base, top, normal, tangent)."""
    f = colon.folds[index]
    top = colon.wall_point(f.s_mm, f.theta_rad)
    base = colon.wall_point(f.s_mm, f.theta_rad, with_polyps=False)
    n = -colon.radial_direction(f.s_mm, f.theta_rad)
    _, T, _, _ = colon.frame_at(f.s_mm)
    T = T - np.dot(T, n) * n
    return base, top, n, T / np.linalg.norm(T)


def target_fold(colon: Colon) -> int:
    """The highest fold at least 40 mm from every polyp: the negative case's target."""
    ok = [i for i, f in enumerate(colon.folds)
          if all(abs(f.s_mm - p.s_mm) > 40.0 for p in colon.polyps) and 30 < f.s_mm < colon.length_mm - 30]
    if not ok:
        ok = list(range(len(colon.folds)))
    return max(ok, key=lambda i: colon.folds[i].height_mm)


def sweep_poses(colon: Colon, settings: PhantomSettings, times_s: np.ndarray) -> np.ndarray:
    """(len(times), 4, 4) T_world_cam at ``times_s`` over a sweep lasting the whole video.

    The tip circles part-way round the polyp (azimuth −35°..35° about the wall normal, seen
    from 55–65° off the normal, i.e. from the side as in the paper's Fig. 5) while the distance
    rocks between the settings' bounds; the view direction wanders a few degrees off the apex
    so the polyp moves in the image. The sweep is shrunk until the tip stays 4 mm inside the
    lumen on the whole path.
    """
    if settings.sweep_target == "fold":
        _, apex, n, T = fold_frame(colon, target_fold(colon))
    else:
        _, apex, n, T = polyp_frame(colon, settings.target_polyp)
    lateral = np.cross(n, T)
    duration = settings.n_frames / settings.fps
    u = np.clip(times_s / duration, 0.0, 1.0)
    d_lo, d_hi = settings.distance_mm
    rng = np.random.default_rng([settings.seed, 31])
    phase = rng.uniform(0, 2 * np.pi, 4)
    for shrink in np.linspace(1.0, 0.4, 13):
        az = np.radians(35.0) * np.sin(np.pi * (u - 0.5)) * shrink
        el = np.radians(60.0 + 5.0 * np.sin(2 * np.pi * u + phase[0]))
        dist = d_lo + (d_hi - d_lo) * (0.5 + 0.5 * np.cos(2 * np.pi * u)) * shrink
        dist = np.maximum(dist, d_lo)
        view = (np.cos(el)[:, None] * n + np.sin(el)[:, None]
                * (-np.cos(az)[:, None] * T + np.sin(az)[:, None] * lateral))
        eyes = apex + dist[:, None] * view
        s, th, rho = colon.tube_coords(eyes)
        margin = colon.wall_radius(np.clip(s, 0, colon.length_mm), th) - rho
        if margin.min() > 4.0:
            break
    poses = []
    for k, e in enumerate(eyes):
        wander = 2.5 * np.array([np.sin(2 * np.pi * u[k] * 1.3 + phase[1]), np.sin(2 * np.pi * u[k] * 0.9 + phase[2]), 0.0])
        target = apex + wander[0] * T + wander[1] * lateral
        roll = np.radians(8.0) * np.sin(2 * np.pi * u[k] + phase[3])
        up = np.cos(roll) * n + np.sin(roll) * lateral
        poses.append(look_at(e, target, up))
    return np.stack(poses)

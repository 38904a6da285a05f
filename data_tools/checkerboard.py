"""Rendered views of a planar checkerboard seen by a known camera: test data for calibration.

Every output pixel is rendered exactly, backwards: the pixel's sub-samples are undistorted
(the camera model inverted by Newton's method, to 1e-12 in normalised coordinates), turned
into rays, intersected with the board plane, and coloured by the checker square they hit.
An S × S box of sub-samples per pixel anti-aliases the edges. The camera, the board and every
pose are known, so a calibration of the images can be compared with the truth.

The board follows OpenCV's ``patternSize``: ``board = (cols, rows)`` inner corners, so
(cols + 1) × (rows + 1) squares with a white margin of one square around them. Board frame:
origin at the first inner corner, x along a row of corners, y down the columns, z = x × y;
the corners are at ``(i · square_mm, j · square_mm, 0)``, as ``calibrateCamera`` takes them.

Run ``python -m data_tools.checkerboard OUT --model opencv`` to write ``OUT/frames/*.png``,
``OUT/truth.json`` and, with ``--video``, ``OUT/video.mp4``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np

from colonmatch.io.intrinsics import Intrinsics

# Gray levels of the print and of the room behind the board.
BLACK, WHITE, BACKGROUND = 25.0, 230.0, 95.0


def default_camera(model: str = "opencv", width: int = 640, height: int = 480) -> Intrinsics:
    """A known camera for the renders.

    ``opencv``: about 63 degrees across, barrel distortion (k1 k2 p1 p2 k3), fx != fy and the
    principal point off centre, so that a calibration has every parameter to find.
    ``pinhole``: the same without distortion. ``fisheye``: an endoscope-like equidistant lens
    of about 140 degrees across (k1..k4).
    """
    sx, sy = width / 640.0, height / 480.0
    if model == "fisheye":
        return Intrinsics(width, height, 262.0 * sx, 260.5 * sy, 321.7 * sx, 237.9 * sy,
                          "fisheye", (0.032, -0.011, 0.004, -0.0008))
    dist = (-0.28, 0.09, 0.0012, -0.0008, -0.012) if model == "opencv" else ()
    return Intrinsics(width, height, 521.3 * sx, 517.9 * sy, 323.4 * sx, 236.8 * sy, model, dist)


@dataclasses.dataclass(frozen=True)
class BoardViews:
    """Rendered views and their truth.

    Attributes:
        images: (N, H, W) uint8 gray images.
        T_cam_board: (N, 4, 4) board-to-camera poses (mm).
        corners_px: (N, cols · rows, 2) true image positions of the inner corners, in
            OpenCV's order (row by row) and pixel convention (centre of pixel 0 at 0.0).
        intrinsics: the camera.
        board: (cols, rows) inner corners.
        square_mm: the side of a square.
    """

    images: np.ndarray
    T_cam_board: np.ndarray
    corners_px: np.ndarray
    intrinsics: Intrinsics
    board: tuple[int, int]
    square_mm: float


def board_points(board: tuple[int, int], square_mm: float) -> np.ndarray:
    """(cols · rows, 3) inner corners in the board frame, row by row (OpenCV's order)."""
    cols, rows = board
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], -1).astype(np.float64) * square_mm


def project(points_cam: np.ndarray, k: Intrinsics) -> np.ndarray:
    """(N, 3) camera-frame points to (N, 2) pixels with OpenCV's own projection (the reference)."""
    pts = np.asarray(points_cam, np.float64).reshape(-1, 1, 3)
    zero = np.zeros(3)
    if k.model == "fisheye":
        px, _ = cv2.fisheye.projectPoints(pts, zero, zero, k.K, np.asarray(k.dist, np.float64))
    else:
        dist = np.asarray(k.dist, np.float64) if k.dist else np.zeros(5)
        px, _ = cv2.projectPoints(pts, zero, zero, k.K, dist)
    return px.reshape(-1, 2)


def pixel_rays(k: Intrinsics, u: np.ndarray, v: np.ndarray, *,
               guess: np.ndarray | None = None) -> np.ndarray:
    """Rays (..., 3) in the camera frame through pixel positions ``u, v`` (any shape).

    The inverse of :func:`project`, by Newton's method; NaN where the model has no inverse
    (outside the range where the lens maps angles one to one, or behind the camera).

    Args:
        guess: (..., 3) rays near the answer (those of nearby pixels) to start from: fewer
            Newton steps. Used by the ``opencv`` model.
    """
    xd = (np.asarray(u, np.float64) - k.cx) / k.fx
    yd = (np.asarray(v, np.float64) - k.cy) / k.fy
    if k.model == "fisheye":
        return _fisheye_rays(xd, yd, k.dist)
    if k.model == "opencv" and any(k.dist):
        x, y = _undistort_opencv(xd, yd, k.dist, None if guess is None else guess[..., :2])
    else:
        x, y = xd, yd
    return np.stack([x, y, np.ones_like(x)], -1)


def _undistort_opencv(xd, yd, dist, guess=None):
    """Solve OpenCV's distortion (k1 k2 p1 p2 [k3]) for the undistorted normalised point."""
    k1, k2, p1, p2 = dist[:4]
    k3 = dist[4] if len(dist) > 4 else 0.0
    if len(dist) > 5 and any(dist[5:]):
        raise ValueError("the renderer takes k1 k2 p1 p2 k3 only")
    r_max = _monotonic_radius(lambda r: r * (1 + k1 * r**2 + k2 * r**4 + k3 * r**6))
    x, y = (xd.copy(), yd.copy()) if guess is None else (
        np.where(np.isfinite(guess[..., 0]), guess[..., 0], xd),
        np.where(np.isfinite(guess[..., 1]), guess[..., 1], yd))
    for _ in range(50):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        d_radial = 2 * k1 + r2 * (4 * k2 + r2 * 6 * k3)       # (d radial / d r²) · 2
        fx = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
        fy = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd
        j11 = radial + x * d_radial * x + 2 * p1 * y + 6 * p2 * x
        j12 = x * d_radial * y + 2 * p1 * x + 2 * p2 * y
        j22 = radial + y * d_radial * y + 6 * p1 * y + 2 * p2 * x
        det = j11 * j22 - j12 * j12                      # the Jacobian is symmetric
        step_x, step_y = (j22 * fx - j12 * fy) / det, (j11 * fy - j12 * fx) / det
        x, y = x - step_x, y - step_y
        if not np.nanmax(np.abs(step_x) + np.abs(step_y), initial=0.0) > 1e-14:
            break                                        # converged (quadratically) everywhere
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    res = np.hypot(x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd,
                   y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd)
    bad = ~(res < 1e-12) | ~(np.sqrt(r2) < r_max)
    return np.where(bad, np.nan, x), np.where(bad, np.nan, y)


def _fisheye_rays(xd, yd, dist):
    """Equidistant fisheye: theta_d = theta (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸), solved for θ."""
    k1, k2, k3, k4 = dist if dist else (0.0, 0.0, 0.0, 0.0)

    def theta_d(t):
        t2 = t * t
        return t * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    t_max = min(_monotonic_radius(theta_d, hi=np.pi / 2), np.pi / 2 - 1e-6)
    rd = np.hypot(xd, yd)
    t = rd.copy()
    for _ in range(50):
        t2 = t * t
        step = (theta_d(t) - rd) / (1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4))))
        t = t - step
        if not np.nanmax(np.abs(step), initial=0.0) > 1e-14:
            break
    bad = ~(np.abs(theta_d(t) - rd) < 1e-12) | ~(t < t_max) | ~(t >= 0)
    scale = np.where(rd > 0, np.sin(t) / np.where(rd > 0, rd, 1.0), 1.0)
    rays = np.stack([xd * scale, yd * scale, np.cos(t)], -1)
    rays[bad] = np.nan
    return rays


def _monotonic_radius(f, hi: float = 3.0) -> float:
    """The first radius in (0, hi] where f stops increasing (hi if it never does)."""
    r = np.linspace(0, hi, 30001)
    bad = np.nonzero(np.diff(f(r)) <= 0)[0]
    return float(r[bad[0]]) if len(bad) else hi


def _rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    return cv2.Rodrigues(np.array([rx, 0.0, 0.0]))[0] @ cv2.Rodrigues(
        np.array([0.0, ry, 0.0]))[0] @ cv2.Rodrigues(np.array([0.0, 0.0, rz]))[0]


def _outline(board: tuple[int, int], square_mm: float, n: int = 16) -> np.ndarray:
    """Points along the edge of the printed board (margin included), board frame."""
    cols, rows = board
    x0, x1, y0, y1 = -2 * square_mm, (cols + 1) * square_mm, -2 * square_mm, (rows + 1) * square_mm
    s = np.linspace(0, 1, n)
    xs, ys = x0 + (x1 - x0) * s, y0 + (y1 - y0) * s
    return np.concatenate([np.stack([xs, np.full(n, y0)], -1), np.stack([xs, np.full(n, y1)], -1),
                           np.stack([np.full(n, x0), ys], -1), np.stack([np.full(n, x1), ys], -1)])


def sample_poses(k: Intrinsics, board: tuple[int, int], square_mm: float, n_views: int, *,
                 seed: int = 0, max_tilt_deg: float = 40.0, border_px: float = 4.0) -> np.ndarray:
    """(n_views, 4, 4) ``T_cam_board`` at varied poses, the whole board inside the image.

    The board centre lies on the ray of a random pixel, at a distance that makes the board
    span 30-75 % of the image's width (measured as angle), facing the camera, then tilted
    about its two axes by up to ``max_tilt_deg`` and turned in plane by up to 30 degrees.
    Drawn by rejection: a pose whose board leaves the image (or the lens's valid range) is
    drawn again.
    """
    rng = np.random.default_rng([seed, 7])
    cols, rows = board
    centre = np.array([(cols - 1) / 2, (rows - 1) / 2, 0.0]) * square_mm
    size_mm = (cols + 3) * square_mm
    outline = np.concatenate([_outline(board, square_mm), np.zeros((64, 1))], -1)
    left, right = _unit(pixel_rays(k, np.array([0.0, k.width - 1.0]), np.full(2, k.cy)))
    hfov = float(np.arccos(np.clip(left @ right, -1.0, 1.0)))      # angle across the image
    poses = []
    for _ in range(200 * n_views):
        if len(poses) == n_views:
            break
        u = k.cx + rng.uniform(-0.4, 0.4) * k.width
        v = k.cy + rng.uniform(-0.4, 0.4) * k.height
        ray = _unit(pixel_rays(k, np.array(u), np.array(v)))
        span = rng.uniform(0.3, 0.75) * min(hfov, np.radians(120))
        dist = size_mm / 2 / np.tan(span / 2)
        # Facing the camera: the board's z axis along the ray (the board is seen from the front).
        z = ray
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        R_face = np.stack([x, np.cross(z, x), z], -1)
        tilt = np.radians(max_tilt_deg)
        R = R_face @ _rotation(rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt),
                               rng.uniform(-np.pi / 6, np.pi / 6))
        t = dist * ray - R @ centre
        pts = outline @ R.T + t
        if np.any(pts[:, 2] <= 1e-3 * dist):
            continue
        if k.model == "fisheye" and np.any(np.arccos(_unit(pts)[:, 2]) >= np.radians(85)):
            continue
        px = project(pts, k)
        back = pixel_rays(k, px[:, 0], px[:, 1])     # NaN: outside the lens's one-to-one range
        if (np.any(~np.isfinite(back)) or np.any(px < border_px)
                or np.any(px[:, 0] > k.width - 1 - border_px)
                or np.any(px[:, 1] > k.height - 1 - border_px)):
            continue
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        poses.append(T)
    if len(poses) < n_views:
        raise ValueError(f"found only {len(poses)} of {n_views} poses that keep the board in view")
    return np.stack(poses)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def render_views(k: Intrinsics, T_cam_board: np.ndarray, board: tuple[int, int], square_mm: float,
                 *, supersample: int = 4, noise_std: float = 0.0, seed: int = 0) -> BoardViews:
    """Render the board at each pose (exact ray casting, ``supersample``² samples a pixel).

    Each pixel centre is cast first. A pixel whose 3 × 3 neighbourhood of centres falls in one
    region (one square, the margin or the background) lies wholly inside it: a boundary
    crossing the pixel would separate two of those nine centres. Only the others, along the
    edges, are supersampled: the image is the same as supersampling every pixel.

    Args:
        T_cam_board: (N, 4, 4) poses, board to camera, mm.
        noise_std: Gaussian sensor noise, gray levels (seeded).
    """
    s = int(supersample)
    offsets = (np.arange(s) + 0.5) / s - 0.5
    dv, du = (o.ravel() for o in np.meshgrid(offsets, offsets, indexing="ij"))    # (s²,)
    uu, vv = np.meshgrid(np.arange(k.width, dtype=np.float64),
                         np.arange(k.height, dtype=np.float64))
    centre = pixel_rays(k, uu, vv)                                               # (H, W, 3)
    shift = np.stack([du / k.fx, dv / k.fy, np.zeros_like(du)], -1)             # (s², 3)
    outline = np.concatenate([_outline(board, square_mm, 64), np.zeros((256, 1))], -1)
    level = np.array([BLACK, WHITE, BACKGROUND])
    kernel = np.ones((3, 3), np.uint8)
    cols, rows = board
    rng = np.random.default_rng([seed, 11])
    images = np.empty((len(T_cam_board), k.height, k.width), np.uint8)
    corners = np.empty((len(T_cam_board), cols * rows, 2))
    obj = board_points(board, square_mm)
    for n, T in enumerate(np.asarray(T_cam_board, np.float64)):
        R, t = T[:3, :3], T[:3, 3]
        # Only the board's bounding box (+3 px) is cast; the rest is background.
        px = project(outline @ R.T + t, k)
        x0, y0 = np.clip(np.floor(px.min(0)).astype(int) - 3, 0, None)
        x1, y1 = np.minimum(np.ceil(px.max(0)).astype(int) + 4, (k.width, k.height))
        region = np.full((k.height, k.width), 2, np.uint8)
        region[y0:y1, x0:x1] = _region(centre[y0:y1, x0:x1], R, t, board, square_mm)
        ys, xs = np.nonzero(cv2.dilate(region, kernel) != cv2.erode(region, kernel))
        # The sub-samples start Newton from their pixel centre's ray, shifted.
        sub = pixel_rays(k, xs[:, None] + du, ys[:, None] + dv,
                         guess=centre[ys, xs][:, None, :] + shift)              # (n, s², 3)
        img = level[region]
        img[ys, xs] = level[_region(sub, R, t, board, square_mm)].mean(-1)
        if noise_std > 0:
            img = img + rng.normal(0.0, noise_std, img.shape)
        images[n] = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        corners[n] = project(obj @ R.T + t, k)
    return BoardViews(images, np.asarray(T_cam_board, np.float64), corners, k, tuple(board),
                      float(square_mm))


def _region(rays: np.ndarray, R: np.ndarray, t: np.ndarray, board: tuple[int, int],
            square_mm: float) -> np.ndarray:
    """Where rays (..., 3) land: 0 a black square, 1 white (square or margin), 2 off the board."""
    cols, rows = board
    # The ray p = s·d meets the plane n·(p − t) = 0 (n = R[:, 2]) at s = n·t / n·d; the hit's
    # board coordinates are Rᵀ(s·d − t).
    a = rays @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (R[:, 2] @ t) / a[..., 2]
        bx = (depth * a[..., 0] - R[:, 0] @ t) / square_mm          # in squares
        by = (depth * a[..., 1] - R[:, 1] @ t) / square_mm
        on_print = (depth > 0) & (bx >= -2) & (bx <= cols + 1) & (by >= -2) & (by <= rows + 1)
        on_squares = (bx >= -1) & (bx < cols) & (by >= -1) & (by < rows)
        black = on_squares & ((np.floor(bx) + np.floor(by)) % 2 == 0)
    return np.where(on_print, np.where(black, 0, 1), 2).astype(np.uint8)


def render_checkerboard(k: Intrinsics | None = None, *, model: str = "opencv",
                        board: tuple[int, int] = (9, 6), square_mm: float = 10.0,
                        n_views: int = 12, seed: int = 0, supersample: int = 4,
                        noise_std: float = 0.0, max_tilt_deg: float = 40.0) -> BoardViews:
    """``n_views`` seeded views of the board by ``k`` (default: :func:`default_camera(model)`)."""
    k = default_camera(model) if k is None else k
    poses = sample_poses(k, board, square_mm, n_views, seed=seed, max_tilt_deg=max_tilt_deg)
    return render_views(k, poses, board, square_mm, supersample=supersample,
                        noise_std=noise_std, seed=seed)


def write_checkerboard(out: str | Path, views: BoardViews, *, video: bool = False,
                       hold: int = 1, fps: float = 10.0) -> Path:
    """Write ``out/frames/NNNNNN.png``, ``out/truth.json`` and, with ``video``, ``out/video.mp4``
    (each view held for ``hold`` frames; H.264 at CRF 12, bit-exact: the same bytes each run)."""
    out = Path(out)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(views.images):
        cv2.imwrite(str(out / "frames" / f"{i:06d}.png"), img)
    truth = {"intrinsics": views.intrinsics.to_json(), "board": list(views.board),
             "square_mm": views.square_mm,
             "T_cam_board": [T.round(9).tolist() for T in views.T_cam_board]}
    if video:
        from data_tools.video import h264_writer

        h, w = views.images.shape[1:]
        writer = h264_writer(out / "video.mp4", (w, h), fps, threads=1)
        for img in views.images:
            rgb = np.ascontiguousarray(np.repeat(img[..., None], 3, -1))
            for _ in range(hold):
                writer.send(rgb)
        writer.close()
        truth["video"] = {"file": "video.mp4", "fps": fps, "hold": hold,
                          "n_frames": hold * len(views.images)}
    (out / "truth.json").write_text(json.dumps(truth, indent=2) + "\n", encoding="utf-8")
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--model", choices=("pinhole", "opencv", "fisheye"), default="opencv")
    p.add_argument("--board", default="9x6", help="inner corners COLSxROWS")
    p.add_argument("--square", type=float, default=10.0, help="square side, mm")
    p.add_argument("--views", type=int, default=12)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", default="640x480", help="WIDTHxHEIGHT")
    p.add_argument("--noise", type=float, default=0.0, help="sensor noise, gray levels")
    p.add_argument("--video", action="store_true", help="also write video.mp4")
    p.add_argument("--hold", type=int, default=1, help="video frames per view")
    a = p.parse_args(argv)
    board = tuple(int(v) for v in a.board.lower().split("x"))
    w, h = (int(v) for v in a.size.lower().split("x"))
    views = render_checkerboard(default_camera(a.model, w, h), board=board, square_mm=a.square,
                                n_views=a.views, seed=a.seed, noise_std=a.noise)
    write_checkerboard(a.out, views, video=a.video, hold=a.hold)
    print(f"wrote {len(views.images)} views to {a.out}")


if __name__ == "__main__":
    main()
